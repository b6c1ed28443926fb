"""The episode's localization is the one pipeline of perception/pipeline.py; this module keeps the old names."""

from perception.pipeline import Localization, TargetLocalizer  # noqa: F401
from perception.pipeline import LocalizeConfig as LocalizationConfig  # noqa: F401

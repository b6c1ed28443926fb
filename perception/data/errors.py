"""Named exceptions of the dataset tools."""

from perception.errors import TeasimError


class DatasetError(TeasimError, ValueError):
    """A sample, label file or dataset folder is malformed; the message names the bad value."""


class LabelmeError(DatasetError):
    """One Labelme annotation file cannot be converted; the message says why."""

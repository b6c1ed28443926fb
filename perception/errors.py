"""Named exceptions shared by every layer (perception at the bottom; the simulator and harvest reuse them)."""


class TeasimError(Exception):
    """Base class of every error teasim raises on purpose."""


class ConfigError(TeasimError, ValueError):
    """A configuration field holds a bad value; the message names the field."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field}={value!r}: {reason}")


class RecordingError(TeasimError):
    """A recording folder is missing files or holds malformed ones."""


class WeightsError(TeasimError, ValueError):
    """A weights file or training checkpoint cannot be used; the message names the file and what is wrong."""

    def __init__(self, path: object, reason: str) -> None:
        self.path = str(path)
        super().__init__(f"{path}: {reason}")

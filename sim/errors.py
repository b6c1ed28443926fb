"""Named exceptions of the simulator; the shared ones are perception.errors' (re-exported here)."""

from perception.errors import ConfigError, RecordingError, TeasimError

__all__ = ["ConfigError", "RecordingError", "SimulationError", "TeasimError"]


class SimulationError(TeasimError):
    """The physics went unstable (non-finite state or MuJoCo's bad-acceleration reset)."""

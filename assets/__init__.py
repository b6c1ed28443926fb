"""Data shipped with teasim (scene configs, trained weights), installed with the package so that a wheel
install finds them: `assets.path("weights/ecs-tea.pt")`."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent


def path(relative: str) -> Path:
    """The installed location of a shipped file (it may not exist: callers say so)."""
    return ROOT / relative

"""Shared fixtures. `import sim` first: it sets MUJOCO_GL=egl before mujoco loads."""

import numpy as np
import pytest

import sim  # noqa: F401


@pytest.fixture(scope="session")
def default_scene():
    """The built-in default scene (built once; tests must reset it before use)."""
    from sim.scene import Scene, SceneConfig

    scene = Scene(SceneConfig())
    yield scene
    scene.close()


@pytest.fixture()
def rng():
    return np.random.default_rng(1234)

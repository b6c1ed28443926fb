"""The time-step check: a scene whose fastest tree mode the semi-implicit step cannot hold is refused before it is
built, naming the limit; refused scenes really blow up when built anyway, accepted ones run."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim import beam
from sim.errors import ConfigError, SimulationError
from sim.scene import STABILITY_MARGIN, Scene, SceneConfig
from sim.wind import WindConfig

CI = SceneConfig.from_toml("assets/scenes/ci.toml")


def config(segments: int, timestep_s: float, wind_mps: float = 3.0) -> SceneConfig:
    return dataclasses.replace(CI, timestep_s=timestep_s, tree=dataclasses.replace(CI.tree, twig_segments=segments),
                               wind=WindConfig(mean_speed_mps=wind_mps))


def test_symplectic_limit_formula():
    """h*w < 2 undamped (the leapfrog limit); damping raises it; the boundary solves h^2 w^2 - 4 zeta w h = 4."""
    assert beam.symplectic_stable(np.array([999.0]), np.array([0.0]), 0.002)[0]
    assert not beam.symplectic_stable(np.array([1001.0]), np.array([0.0]), 0.002)[0]
    z, w = 0.5, 1000.0
    h = 2 * (z + np.sqrt(z * z + 1)) / w
    assert h * h * w * w - 4 * z * w * h == pytest.approx(4.0)
    assert beam.symplectic_stable(np.array([w]), np.array([z]), 0.999 * h)[0]
    assert not beam.symplectic_stable(np.array([w]), np.array([z]), 1.001 * h)[0]


def test_default_time_step_is_accepted_and_runs_in_wind():
    scene = Scene(config(3, 0.002, wind_mps=5.0))
    try:
        limit = min(m.max_timestep_s()[0] for m in scene.tree_modes)
        assert 0.002 < STABILITY_MARGIN * limit
        scene.advance(1.0)
        assert np.isfinite(scene.data.qpos).all()
    finally:
        scene.close()


@pytest.mark.parametrize("segments, timestep_s", [(3, 0.0045), (8, 0.0025)])
def test_refused_configs_really_blow_up(segments, timestep_s):
    cfg = config(segments, timestep_s)
    with pytest.raises(ConfigError) as exc:
        Scene(cfg)
    msg = str(exc.value)
    assert msg.startswith(f"timestep_s={timestep_s}") and "stability limit" in msg and f"twig_segments={segments}" in msg
    scene = Scene(cfg, check_time_step=False)  # built anyway: it does go unstable
    try:
        with pytest.raises(SimulationError, match="unstable at t="):
            scene.advance(1.0)
    finally:
        scene.close()


def test_a_step_just_inside_the_margin_runs():
    probe = Scene(config(3, 0.002), check_time_step=False)
    limit = min(m.max_timestep_s()[0] for m in probe.tree_modes)
    probe.close()
    scene = Scene(config(3, round(0.97 * STABILITY_MARGIN * limit, 5)))
    try:
        scene.advance(1.0)
        assert np.isfinite(scene.data.qpos).all()
    finally:
        scene.close()

"""The time-step check: a scene whose fastest tree mode the semi-implicit step cannot hold is refused before it is
built, naming the limit; refused scenes really blow up when built anyway, accepted ones run. Impact substeps: a
step begun while the tree moves far faster than sway is split, which keeps a kicked twig stable."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from sim import beam
from sim.errors import ConfigError, SimulationError
from sim.scene import STABILITY_MARGIN, Scene, SceneConfig
from sim.substeps import impact_substeps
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
    # built anyway, without impact substeps (which would rescue it by splitting every step): the raw step blows up
    scene = Scene(dataclasses.replace(cfg, substep_speed_rad_s=0.0), check_time_step=False)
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


@pytest.mark.parametrize("speed, per, most, k", [(5.0, 25.0, 32, 1), (25.0, 25.0, 32, 1), (25.01, 25.0, 32, 2),
                                                 (100.0, 25.0, 32, 4), (1e4, 25.0, 32, 32), (100.0, 0.0, 32, 1),
                                                 (float("nan"), 25.0, 32, 1)])
def test_impact_substeps_by_hand(speed, per, most, k):
    assert impact_substeps(speed, per, most) == k


def _kicked(substep_speed_rad_s: float, kick_rad_s: float = 100.0) -> tuple[Scene, int]:
    """The CI scene in 3 m/s wind after 0.2 s, its first twig's root hinge then kicked to kick_rad_s (an arm
    impact's whip): the scene and the kicked dof."""
    scene = Scene(dataclasses.replace(config(3, 0.002), substep_speed_rad_s=substep_speed_rad_s))
    scene.advance(0.2)
    m = scene.model
    dof = int(m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, scene.handles.joints[0][0])])
    scene.data.qvel[dof] = kick_rad_s
    return scene, dof


def test_a_kicked_twig_blows_up_the_plain_step_and_settles_with_impact_substeps():
    """A twig root kicked to 100 rad/s (its tip segments whip faster): the plain 2 ms step goes unstable within
    0.2 s; split into impact substeps it stays finite and is back under the substep speed (sway, ordinary steps)
    within a second, simulated time advancing by whole steps."""
    plain, _ = _kicked(0.0)
    try:
        with pytest.raises(SimulationError, match="unstable at t="):
            plain.step(100)
    finally:
        plain.close()
    scene, _ = _kicked(25.0)
    try:
        t0 = scene.time
        scene.step(500)
        assert scene.time == pytest.approx(t0 + 500 * 0.002, abs=1e-9)
        assert scene.substeps_taken > 0 and np.isfinite(scene.data.qpos).all()
        assert np.max(np.abs(scene.data.qvel[scene.tree_dofadr])) < 25.0
    finally:
        scene.close()


def test_ordinary_steps_are_untouched_by_impact_substeps():
    """Sway in 5 m/s gusts never reaches the substep speed: the same state to the bit with substeps on and off."""
    runs = []
    for per in (25.0, 0.0):
        scene = Scene(dataclasses.replace(config(3, 0.002, wind_mps=5.0), substep_speed_rad_s=per))
        try:
            scene.advance(1.0)
            runs.append((scene.data.qpos.copy(), scene.substeps_taken))
        finally:
            scene.close()
    assert runs[0][1] == 0 and np.array_equal(runs[0][0], runs[1][0])

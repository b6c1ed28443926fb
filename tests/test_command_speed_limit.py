"""ControllerConfig.command_speed_limit: a Cartesian move's joint commands never step faster than the joints can."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from harvest.controller import ControllerConfig, approach_point, limited_step
from harvest.episode import Episode, EpisodeConfig
from sim.keypoints import PICK_INDEX
from sim.scene import SceneConfig


def test_limited_step_by_hand():
    # uniform: (0.12, -0.03, 0.06) has its largest joint at twice the 0.06 limit, so every joint moves half
    assert np.allclose(limited_step(np.array([0.12, -0.03, 0.06]), 0.06), [0.06, -0.015, 0.03])
    # per-joint: only the fast joint is clipped, so the step turns
    assert np.allclose(limited_step(np.array([0.12, -0.03, 0.06]), 0.06, "per-joint"), [0.06, -0.03, 0.06])
    assert np.allclose(limited_step(np.array([0.05, -0.06, 0.0]), 0.06), [0.05, -0.06, 0.0])  # within: as asked
    assert np.allclose(limited_step(np.zeros(6), 0.06), 0.0)


def _command_steps(limit: bool, scaling: str = "uniform", paths: list | None = None) -> np.ndarray:
    """Per-tick joint command steps (ticks, joints) of fast approaches (2 m/s peak) onto the CI scene's shoots;
    with `paths`, each approach's (commands, start point, goal, axis) is appended to it."""
    cfg = EpisodeConfig(scene=SceneConfig.from_toml("assets/scenes/ci.toml").with_seed(0), detector="oracle",
                        controller=dataclasses.replace(ControllerConfig(), command_speed_limit=limit,
                                                       command_speed_scaling=scaling))
    ep = Episode(cfg)
    sent: list[np.ndarray] = []
    tick = ep.controller.tick

    def recording_tick(q, qdot=None, until=None):
        sent.append(np.asarray(q, float).copy())
        return tick(q, qdot, until)

    ep.controller.tick = recording_tick
    try:
        steps = []
        for kp in ep.scene.keypoints_world():
            plan = ep._plan(kp[PICK_INDEX], None)
            if plan is None:
                continue
            ep.controller.move_joints(plan["q_pre"])
            ep.controller.settle()
            sent.clear()
            start = ep.controller.q_cmd.copy()
            p0 = ep.ik.site_pose(start, ep.ik.cutter_site)[0]
            ep.controller.move_linear(kp[PICK_INDEX], plan["axis"], speed_m_s=2.0, up=plan["up"])
            steps.append(np.abs(np.diff(np.vstack([start, *sent]), axis=0)))
            if paths is not None:
                cutter = [ep.ik.site_pose(q, ep.ik.cutter_site)[0] for q in sent]
                paths.append((np.array(cutter), p0, kp[PICK_INDEX].copy(), plan["axis"]))
            if len(steps) == 3:
                return np.vstack(steps)
        raise AssertionError(f"only {len(steps)} reachable shoots on the CI scene")
    finally:
        ep.scene.close()


@pytest.mark.slow
def test_command_steps_stay_within_the_joint_speed():
    cfg = ControllerConfig()
    step = cfg.max_joint_speed_rad_s / cfg.control_hz
    free = _command_steps(False)
    assert free.max() > 1.2 * step  # the IK's own steps (0.157 rad an iteration, 3 a tick) jump further
    limited = _command_steps(True)
    assert limited.max() <= step + 1e-12


def _off_path_m(cutter: np.ndarray, p0: np.ndarray, goal: np.ndarray, axis: np.ndarray) -> float:
    """Largest distance of the commanded cutter points from the asked path (approach_point, densely sampled)."""
    curve = np.array([approach_point(p0, goal, axis, s) for s in np.linspace(0.0, 1.0, 2001)])
    return float(max(np.min(np.linalg.norm(curve - c, axis=1)) for c in cutter))


@pytest.mark.slow
def test_uniform_scaling_keeps_the_cutter_on_its_path():
    # the same fast approaches with the limit applied joint by joint and to the step as a whole: clipping only the
    # saturated joints turns the step, so the commanded cutter leaves the path; scaling the step keeps its direction
    step = ControllerConfig().max_joint_speed_rad_s / ControllerConfig().control_hz
    off = {}
    for scaling in ("per-joint", "uniform"):
        paths: list = []
        steps = _command_steps(True, scaling, paths)
        assert steps.max() <= step + 1e-12
        off[scaling] = [_off_path_m(*p) for p in paths]
    print({k: np.round(np.array(v) * 1000, 2) for k, v in off.items()})
    assert max(off["per-joint"]) > 0.005  # the limit binds on these approaches and bends the clipped path
    assert max(off["uniform"]) < 0.5 * max(off["per-joint"])

"""ControllerConfig.command_speed_limit: a Cartesian move's joint commands never step faster than the joints can."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from harvest.controller import ControllerConfig
from harvest.episode import Episode, EpisodeConfig
from sim.keypoints import PICK_INDEX
from sim.scene import SceneConfig


def _command_steps(limit: bool) -> np.ndarray:
    """Per-tick joint command steps (ticks, joints) of fast approaches (2 m/s peak) onto the CI scene's shoots."""
    cfg = EpisodeConfig(scene=SceneConfig.from_toml("assets/scenes/ci.toml").with_seed(0), detector="oracle",
                        controller=dataclasses.replace(ControllerConfig(), command_speed_limit=limit))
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
            ep.controller.move_linear(kp[PICK_INDEX], plan["axis"], speed_m_s=2.0, up=plan["up"])
            steps.append(np.abs(np.diff(np.vstack([start, *sent]), axis=0)))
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

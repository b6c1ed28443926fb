"""Session 17: before capturing frames the arm waits until the camera has (nearly) stopped, not for the joints.

The camera's velocity is checked against finite differences of its measured pose (sim.camera.camera_pose), and the
wait against the joints' test of `settle`, which in wind lasts the whole settle_max_s."""

from pathlib import Path

import numpy as np
import pytest

from harvest.controller import ControllerConfig
from harvest.episode import Episode, EpisodeConfig
from perception.errors import ConfigError
from sim.camera import camera_pose
from sim.keypoints import PICK_INDEX
from sim.scene import SceneConfig

CI = SceneConfig.from_toml(Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml")


def _episode(controller: ControllerConfig) -> Episode:
    return Episode(EpisodeConfig(scene=CI, detector="oracle", controller=controller))


def _to_first_view(ep: Episode) -> None:
    for kp in ep.scene.keypoints_world():
        plan = ep._plan(kp[PICK_INDEX], None)
        if plan is not None:
            ep.controller.move_joints(plan["q_obs"] if ep.observe_pose == "standoff" else plan["q_pre"])
            return
    pytest.fail("no reachable shoot on the CI scene")


def test_camera_velocity_matches_finite_differences_of_its_pose():
    ep = _episode(ControllerConfig())
    try:
        _to_first_view(ep)  # the arm still lags its command: the camera moves
        sc, dt = ep.scene, ep.scene.model.opt.timestep
        speed, rate = ep.controller.camera_velocity()
        T0 = camera_pose(sc.data, sc.cam_id)
        ep.controller.step_physics(1)
        T1 = camera_pose(sc.data, sc.cam_id)
        fd_speed = np.linalg.norm(T1[:3, 3] - T0[:3, 3]) / dt
        dR = T1[:3, :3] @ T0[:3, :3].T
        fd_rate = np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0)) / dt
    finally:
        sc.close()
    assert speed > 1e-3  # moving, so the comparison means something
    assert speed == pytest.approx(fd_speed, rel=0.05, abs=2e-4)
    assert rate == pytest.approx(fd_rate, rel=0.05, abs=2e-3)


def test_capture_waits_for_a_slow_camera_and_the_old_joint_test_stays_available():
    waits, speeds = {}, {}
    strict = ControllerConfig(capture_speed_m_s=0.01, capture_rate_rad_s=0.01)  # slower than at the transfer's end
    for name, cfg in {"camera": ControllerConfig(), "strict": strict,
                      "joints": ControllerConfig(capture_speed_m_s=0.0)}.items():
        ep = _episode(cfg)
        try:
            _to_first_view(ep)
            waits[name] = ep.controller.settle_camera()
            speeds[name] = ep.controller.camera_velocity()
        finally:
            ep.scene.close()
    print(waits, speeds)
    default = ControllerConfig()
    # the joint test (speed < 0.02 rad/s and within 1 mrad of the command) takes longer than the camera's
    assert waits["camera"] < waits["joints"] <= default.settle_max_s + 1e-9
    for name, cfg in (("camera", default), ("strict", strict)):
        assert waits[name] < cfg.settle_max_s
        speed, rate = speeds[name]
        assert speed < cfg.capture_speed_m_s and rate < cfg.capture_rate_rad_s
    assert waits["strict"] > waits["camera"]  # it had to wait for the slower camera


def test_a_negative_capture_speed_names_the_field():
    with pytest.raises(ConfigError, match="capture_speed_m_s"):
        ControllerConfig(capture_speed_m_s=-0.01)

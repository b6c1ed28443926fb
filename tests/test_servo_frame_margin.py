"""Session 20: the servo re-fuses only while its goal projects servo_frame_margin_px inside the image; session 22:
and only while it is at least servo_min_depth_m along the camera's axis; session 23: both judged from the camera's
pose now (where the new frame would be taken), not from the last frame's."""

import numpy as np
import pytest

from harvest.episode import Episode, EpisodeConfig
from perception.deproject import deproject
from sim.camera import CameraConfig, CameraIntrinsics, in_image
from sim.keypoints import PICK_INDEX
from sim.scene import SceneConfig


def _point_at(intr: CameraIntrinsics, T: np.ndarray, u: float, v: float, z: float) -> np.ndarray:
    """The world point that pixel (u, v) sees at planar depth z (rs2_deproject_pixel_to_point, then the pose)."""
    p_cam = deproject(intr, np.array([u, v], float), np.array(z))
    return T[:3, :3] @ p_cam + T[:3, 3]


def test_in_image_by_pixel_and_margin():
    intr = CameraIntrinsics.from_config(CameraConfig())
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.3]
    h, w = intr.height, intr.width
    centre = _point_at(intr, T, w / 2, h / 2, 0.3)
    assert in_image(intr, T, centre, 16.0)
    low = _point_at(intr, T, w / 2, h - 1 - 10, 0.3)  # 10 px above the lower edge
    assert not in_image(intr, T, low, 16.0)
    assert in_image(intr, T, low, 5.0)
    left = _point_at(intr, T, 20.0, h / 2, 0.25)
    assert in_image(intr, T, left, 16.0) and not in_image(intr, T, left, 24.0)
    below = _point_at(intr, T, w / 2, h + 40, 0.3)  # beyond the lower edge
    assert not in_image(intr, T, below, 0.0)
    behind = T[:3, 3] - 0.3 * T[:3, 2]
    assert not in_image(intr, T, behind, 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("standoff", [False, True])
@pytest.mark.parametrize("min_depth_m, captures", [(0.0, True), (0.25, False)])
def test_servo_frames_only_beyond_the_min_depth(min_depth_m, captures, standoff):
    # at the pre-cut pose the pick point is about 0.21 m along the camera's axis: the servo's goal captures and
    # re-fuses a new frame there only while servo_min_depth_m is nearer than that. Observed from the standoff pose
    # (0.35 m) and then moved to the pre-cut pose, the servo's first frame would be taken at the pre-cut pose, so
    # the rule reads the camera's pose now, not the last observed frame's (session 23)
    cfg = EpisodeConfig(scene=SceneConfig.from_toml("assets/scenes/ci.toml").with_seed(0), detector="oracle",
                        servo_min_depth_m=min_depth_m)
    ep = Episode(cfg)
    try:
        for kp in ep.scene.keypoints_world():
            pick = kp[PICK_INDEX]
            plan = ep._plan(pick, None, standoff=standoff)
            if plan is None:
                continue
            frames = ep.observe(plan["q_obs" if standoff else "q_pre"])
            T_obs = frames[-1].T_world_camera
            if standoff and not float((pick - T_obs[:3, 3]) @ T_obs[:3, 2]) > 0.3:
                continue
            loc = ep._localize(frames, pick, ep.reacquire_gate_m())
            if standoff:
                ep.controller.move_joints(plan["q_pre"])
            T = ep.scene.camera_pose()
            depth = float((pick - T[:3, 3]) @ T[:3, 2])
            if not (0.19 < depth < 0.25 and in_image(ep.scene.intrinsics, T, pick, cfg.servo_frame_margin_px)):
                continue
            goal = ep._servo_goal(loc, frames, loc.keypoints_world[PICK_INDEX])
            before = ep.frame_index
            goal(None)
            goal(0.1)
            assert (ep.frame_index > before) == captures, depth
            return
        raise AssertionError("no shoot of the CI scene is in view from its pre-cut pose")
    finally:
        ep.scene.close()

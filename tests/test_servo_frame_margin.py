"""Session 20: the servo re-fuses only while its goal projects servo_frame_margin_px inside the image."""

import numpy as np

from perception.deproject import deproject
from sim.camera import CameraConfig, CameraIntrinsics, in_image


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

"""The docs/fusion.md chain on synthetic frames: track -> sample -> consistency -> fuse -> deproject."""

import cv2
import numpy as np

from perception.deproject import Intrinsics, deproject
from perception.depth_sampling import sample_depth
from perception.fusion import Estimator, fuse_depth
from perception.tracking import track

H, W = 120, 160
INTR = Intrinsics(W, H, 200.0, 200.0, (W - 1) / 2, (H - 1) / 2, "inverse_brown_conrady")


def test_chain_recovers_keypoint_points_despite_a_depth_outlier():
    rng = np.random.default_rng(4)
    grey = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 1.5)
    grey = cv2.normalize(grey, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    shifts = np.array([[0.0, 0.0], [1.0, 0.4], [2.0, 0.8], [3.0, 1.2], [4.0, 1.6], [5.0, 2.0]])  # no .5 pixels
    frames, depths = [], []
    cols = np.arange(W)[None, :].repeat(H, axis=0)
    for du, dv in shifts:
        m = np.float32([[1, 0, du], [0, 1, dv]])
        frames.append(cv2.cvtColor(cv2.warpAffine(grey, m, (W, H), borderMode=cv2.BORDER_REFLECT), cv2.COLOR_GRAY2RGB))
        z_mm = 500.0 + (cols - du) + rng.normal(0, 1.0, (H, W))  # a depth ramp moving with the texture
        depths.append(np.round(z_mm).astype(np.uint16))
    depths = np.stack(depths)
    kp0 = np.array([[50.0, 40.0], [100.0, 70.0], [80.0, 55.0]])
    u3 = np.floor(kp0[0] + shifts[3] + 0.5).astype(int)
    depths[3, u3[1], u3[0]] = 800  # a 30 cm outlier under keypoint 0 in frame 3

    tracked = track(frames, kp0)
    z = sample_depth(depths, tracked.uv_px)
    z = np.where(tracked.consistent, z, np.nan)
    fused = fuse_depth(z, threshold_m=0.01, rule="adaptive")
    points = deproject(INTR, tracked.uv_px[:, -1], fused.d_hat)

    assert tracked.consistent.all()
    assert fused.rule_used[0] == Estimator.MEDIAN and (fused.rule_used[1:] == Estimator.MEAN).all()
    truth = deproject(INTR, kp0 + shifts[-1], (500.0 + kp0[:, 0]) / 1000.0)
    assert np.abs(points - truth).max() < 2.5e-3

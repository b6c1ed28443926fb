"""Kinematic camera placement: joint angles that put the wrist camera at a standoff, looking at a point.

Used to point the camera at the canopy for recordings and datasets, with the arm's one IK (sim.ik);
closed-loop control of the arm lives in harvest/.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.arm import ArmConfig


@dataclass(frozen=True)
class AimResult:
    """Joint angles found, whether they converged, and the remaining errors."""

    q: np.ndarray
    converged: bool
    position_error_m: float
    angle_error_rad: float


def look_rotation(view_dir: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """World-from-site rotation of a MuJoCo camera frame looking along view_dir with image-up near `up`."""
    z = -np.asarray(view_dir, float) / np.linalg.norm(view_dir)  # MuJoCo cameras look along -z
    y = up - np.dot(up, z) * z
    if np.linalg.norm(y) < 1e-6:
        y = np.array([1.0, 0.0, 0.0]) - z[0] * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def aim_camera(arm: ArmConfig, fovy_deg: float, q0: np.ndarray, target_m: np.ndarray, standoff_m: float,
               view_dir: np.ndarray, seed: int = 0) -> AimResult:
    """Place the camera site at target - standoff*view_dir, looking along view_dir with image-up near world +z:
    the arm's one IK (sim.ik.ArmIK on the camera site), its posture target and first guess q0."""
    from sim.ik import ArmIK, IKConfig

    view_dir = np.asarray(view_dir, float) / np.linalg.norm(view_dir)
    p_goal = np.asarray(target_m, float) - standoff_m * view_dir
    ik = ArmIK(arm, fovy_deg, IKConfig(seed=seed), nominal_q=np.asarray(q0, float))
    res = ik.solve(p_goal, view_dir, q0=np.asarray(q0, float), site=ik.camera_site, up=np.array([0.0, 0.0, 1.0]))
    return AimResult(res.q, res.converged, res.position_error_m, res.axis_error_rad)

"""Kinematic camera placement: joint angles that put the wrist camera at a standoff, looking at a point.

Used to point the camera at the canopy for recordings and datasets; closed-loop control of the arm
lives in harvest/.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from sim.arm import CAMERA_SITE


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


def solve_camera_pose(arm_model: mujoco.MjModel, q0: np.ndarray, target_m: np.ndarray, standoff_m: float,
                      view_dir: np.ndarray, max_iters: int = 400, seed: int = 0,
                      camera_site: str = CAMERA_SITE) -> AimResult:
    """Place the camera site at target - standoff*view_dir, looking along view_dir (mink, restarts on stall)."""
    view_dir = np.asarray(view_dir, float) / np.linalg.norm(view_dir)
    p_goal = np.asarray(target_m, float) - standoff_m * view_dir
    R_goal = look_rotation(view_dir)
    goal = mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(R_goal), p_goal)
    cfg = mink.Configuration(arm_model, q=np.asarray(q0, float).copy())
    task = mink.FrameTask(camera_site, "site", position_cost=1.0, orientation_cost=0.5)
    task.set_target(goal)
    posture = mink.PostureTask(arm_model, cost=1e-3)
    posture.set_target(np.asarray(q0, float))
    joints = [mujoco.mj_id2name(arm_model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(arm_model.njnt)]
    limits = [mink.ConfigurationLimit(arm_model), mink.VelocityLimit(arm_model, {j: np.pi for j in joints if j})]
    rng = np.random.default_rng(seed)
    dt = 0.05
    best = (np.inf, cfg.q.copy(), np.inf, np.inf)
    for it in range(max_iters):
        v = mink.solve_ik(cfg, [task, posture], dt, "daqp", damping=1e-6, limits=limits)
        cfg.integrate_inplace(v, dt)
        T = cfg.get_transform_frame_to_world(camera_site, "site").as_matrix()
        pe = float(np.linalg.norm(T[:3, 3] - p_goal))
        ae = float(np.arccos(np.clip((np.trace(R_goal.T @ T[:3, :3]) - 1) / 2, -1, 1)))
        score = pe + 0.1 * ae
        if score < best[0]:
            best = (score, cfg.q.copy(), pe, ae)
        if pe < 1e-3 and ae < 1e-2:
            return AimResult(cfg.q.copy(), True, pe, ae)
        if it % 100 == 99:  # stalled: restart from a perturbed posture
            cfg.update(np.asarray(q0, float) + rng.normal(0, 0.4, len(q0)))
    return AimResult(best[1], False, best[2], best[3])

"""Inverse kinematics of the arm on mink, the one IK (harvest approaches and camera aiming): site position + axis.

The solver works on a small model of its own: the arm of `sim.arm` plus *static copies* of the
branches near the current target (capsules frozen at the pose they had when `set_obstacles` was
called). The tree's ~100 hinge DOFs therefore never enter the QP, and a `CollisionAvoidanceLimit`
between the arm geoms and those copies keeps an approach from driving the arm through wood.

Tasks: a position `FrameTask` on the site, an `AxisAlignTask` for the site's pointing axis (tool +z
for the cutter, -z for the MuJoCo camera; roll about it is left to the posture), and a weak
`PostureTask`. Limits: joint range, a joint-speed cap per iteration (which keeps the first
Gauss-Newton steps from slamming joints into their limits) and the collision limit. A solve that
stalls restarts from a perturbed posture; a target that is never reached comes back as an
`IKResult` with `converged=False` and a reason - `solve` does not raise for unreachable targets.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from perception.checks import Checked, integer, non_negative, positive, spec
from sim.arm import UR5E_READY_Q, ArmConfig, add_arm, describe_arm

# Pointing axis of each IK site in its own frame: the cutter approaches along tool +z, the MuJoCo
# camera looks along its -z. Secondary ("up") axis: the stem must run along tool y (either sign) to pass
# between the blades, which are offset along tool x; the camera's image-up is its +y, which is tool -y.
CUTTER_AXES = ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0))
CAMERA_AXES = ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0))
READY_SEED_Q = UR5E_READY_Q  # the built-in arm's seed of the ready posture (an arm's own: ArmConfig.ready_q_rad)


@dataclass(frozen=True)
class IKConfig(Checked):
    """Tolerances, step size, restarts and collision margins of the IK solver."""

    PREFIX = "ik"
    position_tol_m: float = spec(1e-3, positive("m"), "position tolerance")
    axis_tol_rad: float = spec(0.01, positive("rad"), "pointing-axis tolerance")
    up_tol_rad: float = spec(0.05, positive("rad"), "roll about the pointing axis, when an up direction is asked for")
    up_cost: float = spec(0.3, positive(), "weight of the up-axis task")
    dt_s: float = spec(0.05, positive("s"), "integration step of one iteration")
    max_joint_speed_rad_s: float = spec(math.pi, positive("rad/s"), "joint-speed cap per iteration (pi: 0.157 rad "
                                                                    "per iteration at dt = 0.05)")
    posture_cost: float = spec(1e-3, positive(), "weight of the posture task")
    axis_cost: float = spec(1.0, positive(), "weight of the pointing-axis task")
    max_iters: int = spec(400, integer(1, 100_000), "iterations before giving up")
    restart_every: int = spec(100, integer(1), "iterations without convergence before a restart from a perturbed "
                                               "posture")
    restart_sigma_rad: float = spec(0.4, positive("rad"), "std of the restart perturbation")
    collision_min_distance_m: float = spec(0.01, non_negative("m"), "closest the arm may come to a branch copy")
    collision_detection_distance_m: float = spec(0.06, positive("m"), "branch copies nearer than this are constrained")
    seed: int = spec(0, integer(0), "restart seed")


@dataclass(frozen=True)
class IKResult:
    """Outcome of one solve: joint angles (best found), convergence and the remaining errors."""

    q: np.ndarray
    converged: bool
    position_error_m: float
    axis_error_rad: float  # of the pointing axis; the up axis error is folded in when one was asked for
    iterations: int
    restarts: int
    reason: str = ""  # why it failed; empty when converged

    @property
    def reachable(self) -> bool:
        return self.converged


@dataclass(frozen=True)
class Capsule:
    """A static obstacle: capsule from p0 to p1 (world, m) with a radius (m)."""

    p0: np.ndarray
    p1: np.ndarray
    radius_m: float
    name: str = ""


@dataclass(frozen=True)
class Box:
    """A static obstacle: box centred at `centre` (world, m) with its axes the columns of `rot` and half-sizes `half_m`
    (m) along them (e.g. a leaf's bounding box: thin across its blade)."""

    centre: np.ndarray
    rot: np.ndarray
    half_m: np.ndarray
    name: str = ""


Obstacle = Capsule | Box


def swept_box(box: Box, direction: np.ndarray, distance_m: float) -> Box:
    """The box in `box`'s own axes that encloses `box` swept distance_m along `direction` (e.g. a leaf that may swing
    that far downwind): the centre moved half the sweep, each half-size grown by the half sweep's extent along it."""
    u = np.asarray(direction, float)
    half_sweep = 0.5 * float(distance_m) * u / np.linalg.norm(u)
    return Box(box.centre + half_sweep, box.rot, box.half_m + np.abs(box.rot.T @ half_sweep), box.name)


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Angle in rad between two (not necessarily unit) vectors."""
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.acos(max(-1.0, min(1.0, c)))


def segment_point_distance(p0: np.ndarray, p1: np.ndarray, x: np.ndarray) -> float:
    """Distance from point x to the segment p0-p1."""
    d = p1 - p0
    L2 = float(d @ d)
    t = 0.0 if L2 == 0 else min(1.0, max(0.0, float((x - p0) @ d) / L2))
    return float(np.linalg.norm(p0 + t * d - x))


def obstacle_distance_m(o: Obstacle, x: np.ndarray) -> float:
    """Distance from point x to the surface of a capsule or box (negative inside a box, 0 inside a capsule's core)."""
    x = np.asarray(x, float)
    if isinstance(o, Box):
        q = np.abs(np.asarray(o.rot, float).T @ (x - np.asarray(o.centre, float))) - np.asarray(o.half_m, float)
        return float(np.linalg.norm(np.maximum(q, 0.0)) + min(float(q.max()), 0.0))
    return max(0.0, segment_point_distance(np.asarray(o.p0, float), np.asarray(o.p1, float), x) - o.radius_m)


def build_ik_model(arm: ArmConfig, fovy_deg: float, obstacles: Sequence[Obstacle] = (),
                   margin_m: float = 0.0) -> mujoco.MjModel:
    """The arm (as in sim.arm) plus static obstacles (capsules, boxes) named obs0..obsM-1 in the world body (with a
    collision margin of `margin_m`: arm-obstacle pairs closer than that are reported as contacts with their
    distance)."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    add_arm(spec, arm, fovy_deg)
    for i, c in enumerate(obstacles):
        if isinstance(c, Box):
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, np.ascontiguousarray(c.rot, float).reshape(9))
            spec.worldbody.add_geom(name=f"obs{i}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=np.asarray(c.centre, float),
                                    quat=quat, size=np.maximum(np.asarray(c.half_m, float), 1e-4), contype=1,
                                    conaffinity=0, margin=margin_m)
        else:
            spec.worldbody.add_geom(name=f"obs{i}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                                    fromto=[*np.asarray(c.p0, float), *np.asarray(c.p1, float)],
                                    size=[max(c.radius_m, 1e-4), 0, 0], contype=1, conaffinity=0, margin=margin_m)
    return spec.compile()


class ClearanceModel:
    """How close the arm comes to static obstacles (capsules, boxes: e.g. the leaves and wood around a target) along
    joint paths: a query of the IK's arm model, not a constraint of the IK (the planner ranks motions with it).

    `clearance_m(q)` is the smallest distance between an arm geom and an obstacle at q, capped at `margin_m`
    (MuJoCo's collision detection with the obstacles' margins); `intrusion_m(qs)` sums margin_m - clearance over
    joint configurations: 0 when the whole path keeps margin_m from every obstacle."""

    def __init__(self, arm: ArmConfig, obstacles: Sequence[Obstacle], margin_m: float,
                 fovy_deg: float = 43.0) -> None:
        if not margin_m > 0:
            raise ValueError(f"ClearanceModel: margin_m must be > 0, not {margin_m!r}")
        self.margin_m = float(margin_m)
        self.obstacles = list(obstacles)
        self.model = build_ik_model(arm, fovy_deg, self.obstacles, self.margin_m)  # contacts from margin_m apart
        names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(self.model.ngeom)]
        self._obstacle = np.array([n is not None and n.startswith("obs") for n in names], bool)
        self.data = mujoco.MjData(self.model)

    def clearance_m(self, q: np.ndarray) -> float:
        """Smallest arm-obstacle distance at joint angles q (negative: penetration), at most margin_m."""
        if not self.obstacles:
            return self.margin_m
        d = self.data
        d.qpos[:] = np.asarray(q, float)
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)
        n = d.ncon
        if n == 0:
            return self.margin_m
        g = d.contact.geom[:n]
        hit = self._obstacle[g[:, 0]] ^ self._obstacle[g[:, 1]]
        return min(self.margin_m, float(d.contact.dist[:n][hit].min())) if hit.any() else self.margin_m

    def intrusion_m(self, qs) -> float:
        """Sum over the configurations of how far each comes inside margin_m of an obstacle (0: clear)."""
        return float(sum(self.margin_m - self.clearance_m(q) for q in qs))

    def path_intrusion_m(self, qs: Sequence[np.ndarray], samples: int) -> float:
        """intrusion_m along the joint-space segments qs[0] -> qs[1] -> ..., `samples` configurations a segment
        (joint_path: the first configuration excluded, each segment's end included)."""
        qs = [np.asarray(q, float) for q in qs]
        return self.intrusion_m([x for a, b in zip(qs[:-1], qs[1:]) for x in joint_path(a, b, samples)])


def joint_path(q0: np.ndarray, q1: np.ndarray, samples: int) -> list[np.ndarray]:
    """`samples` configurations evenly along the joint-space line from q0 (excluded) to q1 (included): the path of a
    minimum-jerk joint move, and near that of a short IK-tracked straight cutter move."""
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    return [q0 + (k / samples) * (q1 - q0) for k in range(1, samples + 1)]


class ArmIK:
    """mink IK for the cutter and the wrist camera, optionally avoiding static branch copies."""

    def __init__(self, arm: ArmConfig, fovy_deg: float = 43.0, config: IKConfig = IKConfig(),
                 nominal_q: np.ndarray | None = None) -> None:
        self.arm = arm
        self.desc = describe_arm(arm)
        self.fovy_deg = fovy_deg
        self.config = config
        self.nominal_q = np.asarray(self.desc.ready_q_rad if nominal_q is None else nominal_q, float)
        self.rng = np.random.default_rng(np.random.SeedSequence([config.seed, 0x1C]))
        self.set_obstacles([])
        if nominal_q is None:
            self.set_nominal(ready_posture(self))

    @property
    def cutter_site(self) -> str:
        return self.desc.cutter_site

    @property
    def camera_site(self) -> str:
        return self.desc.camera_site

    def site_axes(self, site: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(pointing axis, up axis) of an IK site in its own frame: the camera's, or the cutter's."""
        return CAMERA_AXES if site == self.desc.camera_site else CUTTER_AXES

    def set_nominal(self, q: np.ndarray) -> None:
        """Posture target and restart centre."""
        self.nominal_q = np.asarray(q, float).copy()
        self.posture.set_target(self.nominal_q)

    # ------------------------------------------------------------------ model
    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        """Rebuild the IK model with these static obstacles (an empty list removes collision avoidance)."""
        self.obstacles = list(obstacles)
        self._clearance: ClearanceModel | None = None
        self.model = build_ik_model(self.arm, self.fovy_deg, self.obstacles)
        names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(self.model.ngeom)]
        moving = set(self.desc.moving_geoms)
        self.arm_geoms = [n for n in names if n in moving]
        self.configuration = mink.Configuration(self.model, q=self.nominal_q.copy())
        cfg = self.config
        self.limits = [mink.ConfigurationLimit(self.model),
                       mink.VelocityLimit(self.model, {j: cfg.max_joint_speed_rad_s for j in self.desc.joint_names})]
        if self.obstacles:
            self.limits.append(mink.CollisionAvoidanceLimit(
                self.model, geom_pairs=[(self.arm_geoms, [f"obs{i}" for i in range(len(self.obstacles))])],
                minimum_distance_from_collisions=cfg.collision_min_distance_m,
                collision_detection_distance=cfg.collision_detection_distance_m))
        self.posture = mink.PostureTask(self.model, cost=cfg.posture_cost)
        self.posture.set_target(self.nominal_q)
        self._tasks: dict[str, tuple[mink.FrameTask, mink.AxisAlignTask, mink.AxisAlignTask]] = {}

    def _site_tasks(self, site: str) -> tuple[mink.FrameTask, mink.AxisAlignTask, mink.AxisAlignTask]:
        if site not in self._tasks:
            pos = mink.FrameTask(site, "site", position_cost=1.0, orientation_cost=0.0)
            axis_dir, up_dir = self.site_axes(site)
            axis = mink.AxisAlignTask(site, "site", axis=axis_dir, cost=self.config.axis_cost)
            up = mink.AxisAlignTask(site, "site", axis=up_dir, cost=self.config.up_cost)
            self._tasks[site] = (pos, axis, up)
        return self._tasks[site]

    def _set_goal(self, site: str, p_goal: np.ndarray, axis_goal: np.ndarray,
                  up: np.ndarray | None) -> tuple[list, np.ndarray | None]:
        """Targets of the site tasks; returns the task list and the unit up direction (orthogonal to axis)."""
        pos, axis, up_task = self._site_tasks(site)
        pos.set_target(mink.SE3.from_translation(p_goal))
        axis.set_target(axis_goal)
        tasks = [pos, axis, self.posture]
        if up is not None:
            up = np.asarray(up, float) - float(np.dot(up, axis_goal)) * axis_goal
            if np.linalg.norm(up) > 1e-6:
                up = up / np.linalg.norm(up)
                up_task.set_target(up)
                tasks.append(up_task)
            else:
                up = None
        return tasks, up

    # ------------------------------------------------------------------ queries
    def site_frame(self, q: np.ndarray, site: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and rotation (3, 3) of `site` (default: the cutter's) at joint angles q."""
        self.configuration.update(np.asarray(q, float))
        T = self.configuration.get_transform_frame_to_world(site or self.desc.cutter_site, "site").as_matrix()
        return T[:3, 3].copy(), T[:3, :3].copy()

    def site_pose(self, q: np.ndarray, site: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World position and pointing axis of `site` at joint angles q."""
        site = site or self.desc.cutter_site
        p, R = self.site_frame(q, site)
        return p, R @ np.asarray(self.site_axes(site)[0])

    def clearance_m(self, q: np.ndarray) -> float:
        """Smallest distance between arm geoms and the obstacle copies at q, at most 0.5 m (inf without obstacles)."""
        if not self.obstacles:
            return math.inf
        if self._clearance is None:  # built once per obstacle set (set_obstacles resets it)
            self._clearance = ClearanceModel(self.arm, self.obstacles, 0.5, self.fovy_deg)
        return self._clearance.clearance_m(q)

    def nearest_equivalent(self, q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
        """q with each joint shifted by a multiple of 2 pi (same pose) to lie nearest q_ref within its range."""
        q = np.asarray(q, float).copy()
        lo, hi = self.model.jnt_range[:, 0], self.model.jnt_range[:, 1]
        for j in range(len(q)):
            for k in (-2, -1, 1, 2):
                alt = q[j] + 2 * math.pi * k
                if lo[j] <= alt <= hi[j] and abs(alt - q_ref[j]) < abs(q[j] - q_ref[j]):
                    q[j] = alt
        return q

    # ------------------------------------------------------------------ solving
    def _errors(self, site: str, p_goal: np.ndarray, axis_goal: np.ndarray,
                up: np.ndarray | None) -> tuple[float, float, float]:
        """Position error (m), pointing-axis error and up-axis error (rad; 0 without an up goal)."""
        T = self.configuration.get_transform_frame_to_world(site, "site").as_matrix()
        R = T[:3, :3]
        axis_dir, up_dir = self.site_axes(site)
        up_err = 0.0 if up is None else angle_between(R @ np.asarray(up_dir), up)
        return (float(np.linalg.norm(T[:3, 3] - p_goal)), angle_between(R @ np.asarray(axis_dir), axis_goal),
                up_err)

    def iterate(self, q: np.ndarray, p_goal: np.ndarray, axis_goal: np.ndarray, site: str | None = None,
                iterations: int = 1, up: np.ndarray | None = None) -> np.ndarray:
        """A few IK iterations from q towards the goal (online use by the controller); returns the new q."""
        site = site or self.desc.cutter_site
        axis_goal = np.asarray(axis_goal, float) / np.linalg.norm(axis_goal)
        tasks, _ = self._set_goal(site, np.asarray(p_goal, float), axis_goal, up)
        self.configuration.update(np.asarray(q, float))
        for _ in range(iterations):
            v = mink.solve_ik(self.configuration, tasks, self.config.dt_s, "daqp", damping=1e-6, limits=self.limits)
            self.configuration.integrate_inplace(v, self.config.dt_s)
        return self.configuration.q.copy()

    def solve(self, p_goal: np.ndarray, axis_goal: np.ndarray, q0: np.ndarray | None = None,
              site: str | None = None, up: np.ndarray | None = None,
              rng: np.random.Generator | None = None, restarts: bool = True) -> IKResult:
        """Put `site` at p_goal (world, m) with its pointing axis along axis_goal and, if given, its up axis
        towards `up`; an unreachable goal comes back with converged=False (never raised). Restarts draw
        from `rng` (default: the solver's own stream, `self.rng`); without `restarts` only the iterations from q0
        count, so a converged answer lies on q0's branch (where the controller's continuous moves from q0 go)."""
        site = site or self.desc.cutter_site
        cfg = self.config
        rng = self.rng if rng is None else rng
        p_goal = np.asarray(p_goal, float)
        axis_goal = np.asarray(axis_goal, float)
        if not (np.isfinite(p_goal).all() and np.isfinite(axis_goal).all() and np.linalg.norm(axis_goal) > 0):
            return IKResult(np.asarray(q0 if q0 is not None else self.nominal_q, float), False, math.inf, math.inf,
                            0, 0, "target is not finite")
        axis_goal = axis_goal / np.linalg.norm(axis_goal)
        start = np.asarray(self.nominal_q if q0 is None else q0, float).copy()
        tasks, up = self._set_goal(site, p_goal, axis_goal, up)
        self.configuration.update(start)
        best = (math.inf, start.copy(), math.inf, math.inf)
        allow_restarts, n_restarts = restarts, 0
        for it in range(1, cfg.max_iters + 1):
            try:
                v = mink.solve_ik(self.configuration, tasks, cfg.dt_s, "daqp", damping=1e-6, limits=self.limits)
            except Exception:  # an infeasible QP (e.g. started inside the collision margin): restart
                v = None
            if v is not None:
                self.configuration.integrate_inplace(v, cfg.dt_s)
                pe, ae, ue = self._errors(site, p_goal, axis_goal, up)
                score = pe + 0.1 * ae + 0.02 * ue
                if score < best[0]:
                    best = (score, self.configuration.q.copy(), pe, max(ae, ue))
                if pe < cfg.position_tol_m and ae < cfg.axis_tol_rad and ue < cfg.up_tol_rad:
                    return IKResult(self.nearest_equivalent(self.configuration.q, start), True, pe, ae, it,
                                    n_restarts)
            if v is None and not allow_restarts:
                break
            if allow_restarts and (v is None or it % cfg.restart_every == 0):
                if it == cfg.max_iters:
                    break
                n_restarts += 1
                base = self.nominal_q if n_restarts % 2 else start
                q = base + rng.normal(0.0, cfg.restart_sigma_rad, base.shape)
                lo, hi = self.model.jnt_range[:, 0], self.model.jnt_range[:, 1]
                self.configuration.update(np.clip(q, lo + 1e-3, hi - 1e-3))
        _, q_best, pe, ae = best
        why = "" if allow_restarts or it == cfg.max_iters else " (an infeasible step, no restarts)"
        reason = (f"not reached after {it} iterations and {n_restarts} restarts{why}: "
                  f"{pe * 1000:.1f} mm, {math.degrees(ae):.1f} deg off")
        return IKResult(q_best, False, pe, ae, it, n_restarts, reason)


def ready_posture(ik: ArmIK, reach_m: float = 0.45, height_m: float = 0.3) -> np.ndarray:
    """Elbow-up joint angles with the cutter `reach_m` in front of the base (towards the tree) and
    `height_m` above it, pointing at the tree, tool y down (the wrist camera's image up is tool -y, so
    its images are upright); used as nominal posture and home pose."""
    yaw = math.radians(ik.arm.base_yaw_deg)
    u = np.array([math.cos(yaw), math.sin(yaw), 0.0])  # the base's DH x axis points at the tree
    p = np.asarray(ik.arm.base_pos_m, float) + reach_m * u + np.array([0.0, 0.0, height_m])
    res = ik.solve(p, u, q0=np.array(ik.desc.ready_q_rad), up=np.array([0.0, 0.0, -1.0]))
    return res.q


def approach_axis(target_m: np.ndarray, base_m: np.ndarray, stem_dir: np.ndarray | None = None,
                  tilt: float = 0.25) -> np.ndarray:
    """Approach direction: from the arm base towards the target (vertical part scaled by `tilt`), made
    perpendicular to the stem when its direction is known, so the blades close across the stem."""
    d = np.asarray(target_m, float) - np.asarray(base_m, float)
    d[2] *= tilt
    if stem_dir is not None and np.all(np.isfinite(stem_dir)) and np.linalg.norm(stem_dir) > 0:
        s = np.asarray(stem_dir, float) / np.linalg.norm(stem_dir)
        perp = d - float(np.dot(d, s)) * s
        if np.linalg.norm(perp) > 0.2 * np.linalg.norm(d):
            d = perp
    return d / np.linalg.norm(d)

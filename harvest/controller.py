"""Physical arm control: joint targets at a control rate into the position servos while the world steps.

Between two control ticks (50 Hz by default: 10 physics steps of 2 ms) the simulation runs with wind,
so the tree keeps swaying while the arm moves, and the arm's own dynamics, servo lag and contacts
with branches are simulated rather than assumed. Two kinds of motion:

* `move_joints`: a minimum-jerk joint-space profile to an IK solution (transfers between poses);
* `move_linear`: a cutter path that arrives along the approach axis (`approach_point`), re-solved by a few
  IK iterations each tick; `move_tracking`: the same path re-aimed every tick at a moving goal (the servo).

The servos are PD position actuators, force = kp (ctrl - q) - kv qdot, which lag a moving target by
(kv / kp) qdot (0.2 s on the big joints). The controller therefore sends ctrl = q_des + (kv / kp) qdot_des:
velocity feed-forward, so the force becomes kp (q_des - q) + kv (qdot_des - qdot). What is left (inertia
during a re-orienting approach: 3-7 mm at the cut, decaying with kv / kp) the outer loop on the measured joints
removes: ctrl += joint_feedback_gain (q_des - q), a stiffness of (1 + gain) kp (0 = the setpoint alone).

Every physics step is checked for arm-tree contacts; a contact *event* is an (arm geom, tree geom)
pair that touches now and did not one step earlier.

A servoed approach can end on the cut sensor (`CutSensor`): after the path the cutter waits at its goal while
the beams across the blade mouth are read at every physics step, and the blades close `latency_s +
blade_close_s` after the first reading that sees the stem in the mouth (or `blade_close_s` after the wait
runs out); `move_tracking` returns when they have closed, so the cut is scored where the stem is then. While it
waits, a stem the outer beams see beside the blades, or any beam before them, moves the goal towards it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from harvest.timing import StageTimer
from perception.checks import Checked, Flag, Number, OneOf, integer, non_negative, positive, spec
from perception.errors import ConfigError
from sim.ik import ArmIK

COMMAND_SCALINGS = ("uniform", "per-joint")


@dataclass(frozen=True)
class ControllerConfig(Checked):
    """Control rate, speed limits and settling of the physical arm."""

    PREFIX = "controller"
    control_hz: float = spec(50.0, Number(1.0, 1000.0, unit="Hz"), "control rate")
    max_joint_speed_rad_s: float = spec(3.0, positive("rad/s", 10.0),
                                        "peak speed of a joint-space transfer (the UR5e's joints: pi rad/s)")
    min_move_s: float = spec(0.1, positive("s"), "shortest transfer")
    approach_speed_m_s: float = spec(0.5, positive("m/s", 2.0), "peak cutter speed along an approach (UR5e tool: 1 m/s)")
    retreat_speed_m_s: float = spec(1.0, positive("m/s", 2.0), "peak cutter speed backing out after a cut")
    ik_iters_per_tick: int = spec(3, integer(1, 100), "IK iterations per control tick (servo)")
    # on since session 12: the servo's online IK chattered between postures during the sensed cut's wait
    # (docs/harvest.md "Joint commands within the joints' speed")
    command_speed_limit: bool = spec(True, Flag(), "Cartesian moves (approach, servo, retreat): each tick's joint "
                                                   "command moves at most max_joint_speed_rad_s / control_hz from "
                                                   "the last (the IK's own steps may jump further)")
    # uniform since session 22: clipping each joint on its own bends the cutter's path where one joint saturates
    # (near a stretched elbow: 43 mm off the asked path; docs/harvest.md "Joint steps scaled as a whole")
    command_speed_scaling: str = spec("uniform", OneOf(COMMAND_SCALINGS),
                                      "with command_speed_limit: a tick's joint step too fast for one joint is "
                                      "scaled down as a whole (uniform: the cutter keeps its direction, later) or "
                                      "clipped joint by joint (per-joint: the others keep their speed)")
    joint_feedback_gain: float = spec(2.0, Number(0.0, 10.0), "outer loop on the measured joints: the servo setpoint "
                                      "is the command plus this times (command - measured); 0 = setpoint = command")
    settle_speed_rad_s: float = spec(0.02, positive("rad/s"), "settled: every joint slower than this ...")
    settle_error_rad: float = spec(1e-3, positive("rad"), "... and this close to its command")
    settle_max_s: float = spec(0.1, non_negative("s"), "longest wait for settling")
    # session 17: the joints' test above waits out the whole 0.1 s in wind (the servos' lag decays slowly), while a
    # frame only needs a camera that has (nearly) stopped, since every frame carries the camera's measured pose
    capture_speed_m_s: float = spec(0.05, non_negative("m/s", 1.0), "before capturing frames: settled once the "
                                    "camera moves slower than this ... (0 = wait for the joints as settle does)")
    capture_rate_rad_s: float = spec(0.1, non_negative("rad/s", 10.0), "... and turns slower than this")
    cut_ready_m: float = spec(0.0015, positive("m", 0.05), "before the cut: settled once the cutter is this close "
                              "to its goal ...")
    cut_settle_max_s: float = spec(0.1, non_negative("s"), "... or after this long (the servos' lag decays with "
                                   "kv / kp = 0.2 s)")
    base_speed_m_s: float = spec(0.5, positive("m/s", 5.0), "peak speed of the arm's base along a row's rail between "
                                                         "stations")
    base_settle_m: float = spec(0.001, positive("m", 0.1), "the base has arrived once this close to its station ...")
    base_settle_max_s: float = spec(1.0, non_negative("s"), "... and slower than 1 mm/s, or after this long")


@dataclass(frozen=True)
class CutSensor:
    """The cut trigger of a servoed approach: the arm's beams across the blade mouth (sim.arm: rangefinders
    along the approach from inside the mouth; per beam, `tip_range_m` is its distance to the blade tips' plane and
    `across_m` its offset from the blade axis across the mouth). What a beam meets is all the sensor knows (a
    leaf in front of it reads like a stem).

    * Trigger: a beam within `trigger_m` of the blade axis meets a surface between window_m[0] and window_m[1]
      from the tips (negative: inside the mouth): the stem is between the blades.
    * Steering (while waiting for the trigger): the nearest surface any beam meets between steer_m[0] and
      steer_m[1] from the tips says where the stem is (across: that beam's offset; along: its range); the
      goal moves `steer_gain` of the way there per control tick, at most `steer_max_m` from where it was aimed.
    * Neither counts an object that adjacent beams see across more than `stem_width_m` (a leaf face-on).
    * The trigger is read from the wait on, and on the approach path already once the cutter is within `armed_m`
      of the goal (a stem that meets the mouth before the path ends is cut there, not pushed); with
      `armed_past_middle` only in the window's inner half there (the stem's axis past the tips)."""

    tip_range_m: tuple[float, ...]
    across_m: tuple[float, ...]
    window_m: tuple[float, float]
    trigger_m: float
    latency_s: float  # from the state the beams saw to the controller's close command
    blade_close_s: float  # from the command to closed blades (the instant the cut is scored)
    wait_s: float  # longest wait for the beams after the approach path; then the blades close anyway
    steer_m: tuple[float, float] = (0.0, 0.0)
    steer_gain: float = 0.0  # 0: no steering
    steer_max_m: float = 0.0
    stem_width_m: float = math.inf  # wider objects (adjacent beams meeting one surface) are not stems
    armed_m: float = 0.0  # the beams are read on the path too once the cutter is this near the goal (0: from the wait)
    armed_past_middle: bool = False  # ... and trigger there only in the window's inner half

    def _relative(self, ranges_m: np.ndarray) -> np.ndarray:
        """Each reading's distance from the blade tips along its beam, NaN where the beam met nothing or met an
        object wider than a stem: a run of beams, adjacent across the mouth, whose readings lie in the steering
        band (or the window) within 5 mm of their neighbours' and span more than stem_width_m (a leaf face-on)."""
        r = np.asarray(ranges_m, float)
        rel = np.where(r >= 0, r - np.asarray(self.tip_range_m, float), np.nan)
        if math.isfinite(self.stem_width_m):
            lo, hi = min(self.steer_m[0], self.window_m[0]), max(self.steer_m[1], self.window_m[1])
            x = np.asarray(self.across_m, float)
            order = np.argsort(x)
            with np.errstate(invalid="ignore"):
                near = (rel >= lo) & (rel <= hi)
            run: list[int] = []
            for i in [*order, -1]:  # -1 closes the last run
                if i >= 0 and near[i] and (not run or abs(rel[i] - rel[run[-1]]) <= 0.005):
                    run.append(i)
                    continue
                if run and x[run[-1]] - x[run[0]] > self.stem_width_m + 1e-6:  # (1 um: rounding)
                    rel[run] = np.nan
                run = [i] if i >= 0 and near[i] else []
        return rel

    def stem_in_mouth(self, ranges_m: np.ndarray, past_middle: bool = False) -> bool:
        """True when an inner beam's reading (-1: it met nothing) lies inside the blade window (with `past_middle`:
        in its inner half, the stem's axis past the tips - for a cutter still moving in on its path)."""
        rel = self._relative(ranges_m)
        inner = np.abs(np.asarray(self.across_m, float)) <= self.trigger_m
        hi = 0.5 * (self.window_m[0] + self.window_m[1]) if past_middle else self.window_m[1]
        with np.errstate(invalid="ignore"):
            return bool(np.any(inner & (rel >= self.window_m[0]) & (rel <= hi)))

    def steer(self, ranges_m: np.ndarray) -> tuple[float, float] | None:
        """(across, along) in m from the blade tips' centre to where the goal should move to put the stem seen
        nearest in the middle of the blade window, or None when no beam sees a surface in the steering band."""
        rel = self._relative(ranges_m)
        with np.errstate(invalid="ignore"):
            ok = (rel >= self.steer_m[0]) & (rel <= self.steer_m[1])
        if not ok.any():
            return None
        i = int(np.flatnonzero(ok)[np.argmin(np.asarray(ranges_m, float)[ok])])
        return float(self.across_m[i]), float(rel[i] - 0.5 * (self.window_m[0] + self.window_m[1]))


def _charged(kind: str):
    """Charge the simulated time a motion method takes to the budget's "phase:kind" stage."""
    def wrap(method):
        @functools.wraps(method)
        def charged(self, *args, **kwargs):
            with self.budget.stage(f"{self.phase}:{kind}"):
                return method(self, *args, **kwargs)
        return charged
    return wrap


def limited_step(dq: np.ndarray, max_step: float, scaling: str = "uniform") -> np.ndarray:
    """A joint step with no joint moving more than max_step: the whole step scaled by max_step / its largest
    component (uniform: the same direction in joint space), or each component clipped (per-joint)."""
    dq = np.asarray(dq, float)
    if scaling == "per-joint":
        return np.clip(dq, -max_step, max_step)
    peak = float(np.max(np.abs(dq))) if dq.size else 0.0
    return dq * (max_step / peak) if peak > max_step else dq


def approach_point(p0: np.ndarray, goal: np.ndarray, axis: np.ndarray, progress: float) -> np.ndarray:
    """Point at `progress` (0 -> p0, 1 -> goal) of a path that ends moving along `axis` onto the goal.

    With d the distance from p0 to the goal along the axis and e the rest of the offset (across the
    axis), the point is goal - (1 - m) d axis + (1 - m)^2 e: it starts at p0 and its lateral offset
    vanishes quadratically, so the last part of the approach runs along the axis (the blades come in
    across the stem instead of sweeping sideways into it)."""
    p0, goal = np.asarray(p0, float), np.asarray(goal, float)
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    off = goal - p0
    d = float(off @ a)
    e = p0 - (goal - d * a)
    r = 1.0 - progress
    return goal - r * d * a + r * r * e


def min_jerk(s: float) -> float:
    """Minimum-jerk progress 10s^3 - 15s^4 + 6s^5 on [0, 1]."""
    s = min(1.0, max(0.0, s))
    return s * s * s * (10 - 15 * s + 6 * s * s)


def min_jerk_rate(s: float) -> float:
    """d(min_jerk)/ds = 30 s^2 (1 - s)^2."""
    s = min(1.0, max(0.0, s))
    return 30.0 * s * s * (1 - s) * (1 - s)


class ArmController:
    """Drives `scene`'s arm actuators from joint targets and steps the scene in between."""

    def __init__(self, scene, ik: ArmIK, config: ControllerConfig = ControllerConfig(),
                 timer: StageTimer | None = None, on_tick: Callable[[], None] | None = None) -> None:
        self.scene = scene
        self.ik = ik
        self.config = config
        self.timer = timer or StageTimer()
        self.on_tick = on_tick
        dt = scene.model.opt.timestep
        self.steps_per_tick = max(1, int(round(1.0 / (config.control_hz * dt))))
        self.q_cmd = scene.data.qpos[scene.arm_qadr].copy()
        act = scene.arm_actuators
        self.kv_over_kp = -scene.model.actuator_biasprm[act, 2] / scene.model.actuator_gainprm[act, 0]
        self.ctrl_range = scene.model.actuator_ctrlrange[act].copy()
        self.contact_events = 0
        self.contact_log: list[tuple[str, int, int]] = []  # ("phase:motion", geom, geom) of every contact event
        self._pairs: set[tuple[int, int]] = set()
        self.ignore_geoms = np.zeros(scene.model.ngeom, dtype=bool)  # e.g. the target shoot the blades must touch
        # Contact events with the ignored geoms (the target shoot's own), logged apart: not arm-tree contacts, but
        # a blade held by the target's own leaf misses its stem.
        self.target_contact_log: list[tuple[str, int, int]] = []
        self._target_pairs: set[tuple[int, int]] = set()
        # Simulated seconds per "phase:motion" (the cycle-time budget); the episode sets `phase` to its state.
        self.budget = StageTimer(clock=lambda: float(scene.data.time))
        self.phase = ""
        self.last_cut_trigger: str | None = None  # how move_tracking's last cut closed: "beam", "timeout" or None

    # ------------------------------------------------------------------ state
    @property
    def q(self) -> np.ndarray:
        """Measured joint angles."""
        return self.scene.data.qpos[self.scene.arm_qadr].copy()

    def cutter_pos(self) -> np.ndarray:
        return self.scene.data.site_xpos[self.scene.cutter_site].copy()

    def reset_command(self) -> None:
        """Take the current (kinematically set) arm pose as the command."""
        self.q_cmd = self.q
        self._pairs = set()
        self._target_pairs = set()

    def _contact_pairs(self) -> tuple[set[tuple[int, int]], set[tuple[int, int]]]:
        """Arm-tree geom pairs in contact now, and arm-target pairs (the ignored geoms)."""
        d = self.scene.data
        n = d.ncon
        if n == 0:
            return set(), set()
        g = d.contact.geom[:n]
        arm = self.scene.arm_geom_mask
        tree = self.scene.tree_geom_mask & ~self.ignore_geoms
        own = self.ignore_geoms
        hit = (arm[g[:, 0]] & tree[g[:, 1]]) | (arm[g[:, 1]] & tree[g[:, 0]])
        mine = (arm[g[:, 0]] & own[g[:, 1]]) | (arm[g[:, 1]] & own[g[:, 0]])
        return {(int(a), int(b)) for a, b in g[hit]}, {(int(a), int(b)) for a, b in g[mine]}

    # ------------------------------------------------------------------ stepping
    def step_physics(self, n: int, until: Callable[[], bool] | None = None) -> bool:
        """n physics steps holding the current command, counting new arm-tree contacts; with `until`, stop after
        the first step at which it returns True (then True)."""
        sc = self.scene
        with self.timer.stage("physics"):
            for _ in range(n):
                sc.step(1)
                pairs, mine = self._contact_pairs() if sc.data.ncon else (set(), set())
                new, new_mine = pairs - self._pairs, mine - self._target_pairs
                if new or new_mine:
                    where = self.budget.current or self.phase
                    self.contact_events += len(new)
                    self.contact_log.extend((where, a, b) for a, b in sorted(new))
                    self.target_contact_log.extend((where, a, b) for a, b in sorted(new_mine))
                self._pairs, self._target_pairs = pairs, mine
                if until is not None and until():
                    return True
        return False

    def _limited(self, q_prev: np.ndarray, q: np.ndarray) -> np.ndarray:
        """q, moved at most one tick of max_joint_speed_rad_s from q_prev per joint (with command_speed_limit)."""
        cfg = self.config
        if not cfg.command_speed_limit:
            return q
        return q_prev + limited_step(q - q_prev, cfg.max_joint_speed_rad_s / cfg.control_hz,
                                     cfg.command_speed_scaling)

    def _command(self, q_target: np.ndarray, qdot_target: np.ndarray | None = None) -> None:
        """Write the servo setpoints for a joint target (and its velocity, fed forward)."""
        self.q_cmd = np.asarray(q_target, float).copy()
        ctrl = self.q_cmd if qdot_target is None else self.q_cmd + self.kv_over_kp * qdot_target
        if self.config.joint_feedback_gain > 0:  # stiffer tracking from the encoders: lag decays (1 + gain)x faster
            ctrl = ctrl + self.config.joint_feedback_gain * (self.q_cmd - self.q)
        self.scene.data.ctrl[self.scene.arm_actuators] = np.clip(ctrl, self.ctrl_range[:, 0], self.ctrl_range[:, 1])

    def tick(self, q_target: np.ndarray, qdot_target: np.ndarray | None = None,
             until: Callable[[], bool] | None = None) -> bool:
        """Send one joint target (with its velocity for feed-forward) and run one control period (with `until`:
        cut short at the first physics step it returns True, then True)."""
        self._command(q_target, qdot_target)
        stopped = self.step_physics(self.steps_per_tick, until)
        if self.on_tick is not None:
            self.on_tick()
        return stopped

    def camera_velocity(self) -> tuple[float, float]:
        """The wrist camera's speed (m/s) and turn rate (rad/s) now, in the world frame."""
        v = np.zeros(6)  # (angular, linear)
        mujoco.mj_objectVelocity(self.scene.model, self.scene.data, mujoco.mjtObj.mjOBJ_CAMERA, self.scene.cam_id,
                                 v, 0)
        return float(np.linalg.norm(v[3:])), float(np.linalg.norm(v[:3]))

    @_charged("settle")
    def settle_camera(self) -> float:
        """Hold until the camera moves slower than capture_speed_m_s and turns slower than capture_rate_rad_s (or
        settle_max_s passes); returns the time taken. With capture_speed_m_s = 0, the joints' test of `settle`."""
        cfg = self.config
        if cfg.capture_speed_m_s == 0:
            return self._hold_until(self._joints_settled, cfg.settle_max_s)

        def slow() -> bool:
            speed, rate = self.camera_velocity()
            return speed < cfg.capture_speed_m_s and rate < cfg.capture_rate_rad_s
        return self._hold_until(slow, cfg.settle_max_s)

    def _joints_settled(self) -> bool:
        cfg = self.config
        return bool(np.max(np.abs(self.scene.data.qvel[self.scene.arm_dofadr])) < cfg.settle_speed_rad_s
                    and np.max(np.abs(self.q - self.q_cmd)) < cfg.settle_error_rad)

    def _hold_until(self, done: Callable[[], bool], limit_s: float) -> float:
        """Keep the command, one tick at a time, until `done()` or limit_s passes; returns the time taken."""
        t0 = self.scene.time
        while self.scene.time - t0 < limit_s and not done():
            self.tick(self.q_cmd)
        return self.scene.time - t0

    @_charged("hold")
    def hold(self, seconds: float) -> None:
        """Keep the current command for (about) `seconds`."""
        for _ in range(max(0, int(round(seconds * self.config.control_hz)))):
            self.tick(self.q_cmd)

    @_charged("capture")
    def advance_to(self, t: float) -> None:
        """Step physics (holding the command) until the simulated time reaches t (nearest step)."""
        n = int(round((t - self.scene.time) / self.scene.model.opt.timestep))
        self.step_physics(max(0, n))

    # ------------------------------------------------------------------ motions
    @_charged("transfer")
    def move_joints(self, q_goal: np.ndarray, max_speed_rad_s: float | None = None) -> float:
        """Minimum-jerk joint-space move from the current command to q_goal; returns its duration in s."""
        cfg = self.config
        vmax = max_speed_rad_s or cfg.max_joint_speed_rad_s
        q0 = self.q_cmd.copy()
        q_goal = np.asarray(q_goal, float)
        span = float(np.max(np.abs(q_goal - q0)))
        duration = max(cfg.min_move_s, 1.875 * span / vmax)  # min-jerk peak speed is 1.875x the mean
        n = max(1, int(math.ceil(duration * cfg.control_hz)))
        T = n / cfg.control_hz
        for k in range(1, n + 1):
            self.tick(q0 + min_jerk(k / n) * (q_goal - q0), min_jerk_rate(k / n) / T * (q_goal - q0))
        return T

    @_charged("linear")
    def move_linear(self, p_goal: np.ndarray, axis: np.ndarray, speed_m_s: float | None = None,
                    up: np.ndarray | None = None) -> float:
        """Cutter path from where the command puts it now to p_goal, arriving along `axis` (approach_point,
        min-jerk in time), IK re-solved every tick. A retreat along the axis is a straight line."""
        cfg = self.config
        speed = speed_m_s or cfg.approach_speed_m_s
        with self.timer.stage("ik"):
            p0, _ = self.ik.site_pose(self.q_cmd, self.ik.cutter_site)
        p_goal = np.asarray(p_goal, float)
        dist = float(np.linalg.norm(p_goal - p0))
        n = max(1, int(math.ceil(max(cfg.min_move_s, 1.875 * dist / speed) * cfg.control_hz)))
        q = self.q_cmd.copy()
        for k in range(1, n + 1):
            q_prev = q
            with self.timer.stage("ik"):
                q = self._limited(q_prev, self.ik.iterate(q, approach_point(p0, p_goal, axis, min_jerk(k / n)), axis,
                                                          self.ik.cutter_site, cfg.ik_iters_per_tick, up=up))
            self.tick(q, (q - q_prev) * cfg.control_hz)
        return n / cfg.control_hz

    @_charged("servo")
    def move_tracking(self, goal: Callable[[float | None], np.ndarray], axis: np.ndarray,
                      up: np.ndarray | None = None, speed_m_s: float | None = None, hold_max_s: float = 0.0,
                      window_m: float = 0.0, sensor: CutSensor | None = None, close_on_timeout: bool = True) -> float:
        """The approach of `move_linear` to a moving goal: `goal(remaining_s)` is asked every tick with the
        time left on the path (None before the path is planned; it may capture frames, re-localize and
        predict the pick point at the cut) and the min-jerk path from the start is re-aimed at its answer; after the path's
        duration the cutter keeps following the goal until it is within `window_m` of the cutter (the
        blade window) or `hold_max_s` passes. With a `sensor` it follows the goal for up to sensor.wait_s instead,
        reading the beams at every physics step, and returns once the blades have closed: sensor.latency_s +
        blade_close_s after the state in which they first saw the stem in the mouth, or blade_close_s after the
        wait ran out (`last_cut_trigger` says which: "beam" or "timeout"; None without a sensor), unless
        `close_on_timeout` is False: then a wait that runs out leaves the blades open. Returns the time taken."""
        cfg = self.config
        sc = self.scene
        speed = speed_m_s or cfg.approach_speed_m_s
        t0 = sc.time
        self.last_cut_trigger = None
        with self.timer.stage("ik"):
            p0, _ = self.ik.site_pose(self.q_cmd, self.ik.cutter_site)
        target = np.asarray(goal(None), float)
        n = max(1, int(math.ceil(max(cfg.min_move_s, 1.875 * float(np.linalg.norm(target - p0)) / speed)
                                 * cfg.control_hz)))
        n_hold = int(round((hold_max_s if sensor is None else sensor.wait_s) * cfg.control_hz))
        beams = sensor if sensor is not None and sensor.tip_range_m else None  # the sensor whose beams are read
        seen = seen_moving = None
        if beams is not None:
            b = beams

            def seen() -> bool:  # the stem in the mouth (the wait at the path's end)
                return b.stem_in_mouth(sc.beam_ranges_m())

            def seen_moving() -> bool:  # ... with the cutter still moving in along its path
                return b.stem_in_mouth(sc.beam_ranges_m(), past_middle=b.armed_past_middle)
        q = self.q_cmd.copy()
        stopped = armed = False
        shift = np.zeros(3)  # the sensor's steering of the goal (world frame)
        for k in range(1, n + n_hold + 1):
            if k > 1:
                target = np.asarray(goal(max(0, n - k + 1) / cfg.control_hz), float)
            if sensor is None and k > n and float(np.linalg.norm(self.cutter_pos() - target)) <= window_m:
                return (k - 1) / cfg.control_hz
            q_prev = q
            with self.timer.stage("ik"):
                q = self._limited(q_prev, self.ik.iterate(q, approach_point(p0, target + shift, axis,
                                                                            min_jerk(min(k, n) / n)), axis,
                                                          self.ik.cutter_site, cfg.ik_iters_per_tick, up=up))
            if beams is not None and not armed and (k > n or float(np.linalg.norm(self.cutter_pos() - target - shift))
                                                    <= beams.armed_m):
                armed = True
                sc.enable_beams(True)  # from the wait on (or nearer than armed_m): a step reads its start's rays
            until = (seen if k > n else seen_moving) if armed else None
            stopped = self.tick(q, (q - q_prev) * cfg.control_hz, until=until)
            if stopped:
                break
            to = beams.steer(sc.beam_ranges_m()) if beams is not None and k > n and beams.steer_gain > 0 else None
            if beams is not None and to is not None:
                # move the goal towards the stem the beams see beside or before the blades
                R = sc.data.site_xmat[sc.cutter_site].reshape(3, 3)
                shift = shift + beams.steer_gain * (to[0] * R[:, 0] + to[1] * R[:, 2])
                norm = float(np.linalg.norm(shift))
                if norm > beams.steer_max_m:
                    shift *= beams.steer_max_m / norm
        if sensor is None:
            return (n + n_hold) / cfg.control_hz
        sc.enable_beams(False)
        dt = float(sc.model.opt.timestep)
        # Beams: the state they saw began the last step; then the signal's latency and the blades' closing.
        close_at = (sc.time - dt + sensor.latency_s if stopped else sc.time) + sensor.blade_close_s
        self.last_cut_trigger = "beam" if stopped else "timeout"
        self._command(self.q_cmd)  # hold where the cutter is while the blades close
        if not stopped and not close_on_timeout:
            return sc.time - t0
        self.step_physics(max(0, int(math.ceil((close_at - sc.time) / dt - 1e-9))))
        return sc.time - t0

    @_charged("travel")
    def move_base(self, rail_m: float) -> float:
        """Drive the arm's base along the row's rail to `rail_m` (minimum-jerk, peak base_speed_m_s, velocity
        feed-forward into the carriage's position servo) holding the arm at its command, then wait until the
        carriage is within base_settle_m and slower than 1 mm/s (or base_settle_max_s); returns the time taken."""
        sc, cfg = self.scene, self.config
        if sc.rail_actuator is None:
            raise ConfigError("rail_m", rail_m, "needs a row of more than one tree (the scene has no rail)")
        lo, hi = sc.model.actuator_ctrlrange[sc.rail_actuator]
        if not lo <= rail_m <= hi:
            raise ConfigError("rail_m", rail_m, f"must be in [{lo:g}, {hi:g}] m (the rail)")
        t0 = sc.time
        act = sc.rail_actuator
        kv_over_kp = -sc.model.actuator_biasprm[act, 2] / sc.model.actuator_gainprm[act, 0]
        s0 = float(sc.data.ctrl[act])
        n = max(1, int(math.ceil(max(cfg.min_move_s, 1.875 * abs(rail_m - s0) / cfg.base_speed_m_s) * cfg.control_hz)))
        T = n / cfg.control_hz
        for k in range(1, n + 1):
            sc.data.ctrl[act] = s0 + min_jerk(k / n) * (rail_m - s0) + kv_over_kp * min_jerk_rate(k / n) / T * (rail_m - s0)
            self.tick(self.q_cmd)
        sc.data.ctrl[act] = rail_m
        t1 = sc.time
        while sc.time - t1 < cfg.base_settle_max_s and not (
                abs(sc.rail_m() - rail_m) <= cfg.base_settle_m and abs(sc.data.qvel[sc.rail_dofadr]) < 1e-3):
            self.tick(self.q_cmd)
        return sc.time - t0

    @_charged("settle")
    def settle(self, max_s: float | None = None, at_m: np.ndarray | None = None) -> float:
        """Hold until every joint is slow and at its command - or, with `at_m`, until the cutter is within
        `cut_ready_m` of that point - or max_s passes; returns the time taken."""
        cfg = self.config
        limit = (cfg.settle_max_s if at_m is None else cfg.cut_settle_max_s) if max_s is None else max_s
        if at_m is None:
            return self._hold_until(self._joints_settled, limit)
        return self._hold_until(lambda: float(np.linalg.norm(self.cutter_pos() - at_m)) <= cfg.cut_ready_m, limit)

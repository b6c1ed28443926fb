"""The closed-loop harvest episode: survey, pick a target, observe, localize, approach, cut, repeat.

States (`State`), per target after one survey:

    SURVEY -> SELECT -> OBSERVE -> LOCALIZE -> PRECUT -> APPROACH -> CUT -> RETREAT -> SELECT ... -> DONE

* SURVEY: the wrist camera looks at the canopy from `survey_points_m` (camera IK, physical moves);
  detections are placed in the world from single frames and merged into candidates.
* SELECT: candidates with a score >= `min_score` (`min_score_one_view` when one survey view saw them) and a
  visible pick point, nearest the arm base first;
  the first whose observation, pre-cut and cut poses all solve (with collision avoidance against
  static copies of nearby branches) is the target; unreachable ones are dropped.
* OBSERVE: camera at `standoff_m` from the pick point, looking along the approach; N frames at the
  camera rate (scene.config.camera.fps) while the tree sways.
* LOCALIZE: the one pipeline of perception.pipeline (re-acquire the target in a gate sized from the
  expected sway, refresh its keypoints in every frame, deproject every frame, fuse in 3-D) -> pick point.
* PRECUT / APPROACH: joint move to `precut_offset_m` before the fused pick point along the approach
  axis, then a straight IK-tracked approach to it, and settling.
* CUT: success when the cutter site is within `cut_tolerance_m` of the *true* pick point at that
  instant; the shoot is then removed from the scene. RETREAT backs out along the approach.

In a row of trees (`scene.row.count` > 1) the arm's base rides a rail along the row: after the first tree,
TRAVEL drives it to the next tree's station (arm in its ready posture, `controller.move_base`), and the survey
and targets above run again there (`targets` and `time_budget_s` per tree); every target records its station.

Ground truth is used only to score (and, for the oracle detector, as its input); the arm is driven
by the estimates alone. The episode stops after `targets` attempts, when the simulated time passes
`time_budget_s`, or when no reachable candidate is left.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Callable, Mapping
from typing import Any

import mujoco
import numpy as np

from harvest.controller import ArmController, CutSensor
from harvest.detectors import build_detector, resolve_detector
from harvest.episode_config import (
    APPROACHES,
    DEFAULT_SURVEY_POINTS_M,
    MAX_TARGETS,
    OBSERVE_POSES,
    TARGET_ORDERS,
    EpisodeConfig,
)
from harvest.metrics import cut_offset_mm
from harvest.results import (
    EpisodeResult,
    StationResult,
    TargetResult,
    cut_miss_note,
    no_shoot_note,
    out_of_reach_note,
    shoot_parts_met,
)
from harvest.survey import (
    LEAF3_NODE,
    Candidate,
    gate_offset_m,
    implausible_shoot,
    merge_candidates,
    ray_distance_m,
    shoot_distance_m,
    worth_a_target,
)
from harvest.timing import StageTimer
from harvest.transfer import TransferPath, clear_transfer
from perception.deproject import Intrinsics
from perception.errors import ConfigError
from perception.metrics3d import keypoint_errors_mm
from perception.pipeline import (
    CameraModel,
    Localization,
    Status,
    TargetLocalizer,
    associate,
    predict_reverting,
    single_frame_world,
)
from sim.camera import in_image
from sim.ik import (
    ArmIK,
    Box,
    Capsule,
    ClearanceModel,
    IKResult,
    Obstacle,
    approach_axis,
    obstacle_distance_m,
    segment_point_distance,
    swept_box,
)
from sim.keypoints import PICK_INDEX
from sim.rotations import axis_rotation
from sim.scene import Frame, Scene

__all__ = [
    "APPROACHES", "DEFAULT_SURVEY_POINTS_M", "MAX_TARGETS", "OBSERVE_POSES", "TARGET_ORDERS",
    "TRUTH_MATCH_M", "Episode", "EpisodeConfig", "EpisodeResult", "NullRecorder", "State", "StationResult",
    "TargetResult", "TimedRecorder", "cut_miss_note", "frame_truth", "run_episode", "shoot_parts_met", "twins_dropped",
]  # EpisodeConfig lives in harvest.episode_config, the results and the scorer's notes in harvest.results

# The scorer's match (ground truth, scoring only): a candidate is the true shoot whose pick point lies this close.
TRUTH_MATCH_M = 0.03


class State(enum.Enum):
    SURVEY = "survey"
    SELECT = "select"
    OBSERVE = "observe"
    LOCALIZE = "localize"
    PRECUT = "precut"
    APPROACH = "approach"
    CUT = "cut"
    RETREAT = "retreat"
    TRAVEL = "travel"  # a row: the base drives along the rail to the next tree's station
    DONE = "done"


class NullRecorder:
    """Recorder interface with no output (see harvest.recorder.EpisodeRecorder)."""

    def __getattr__(self, name: str) -> Callable[..., None]:
        return lambda *a, **k: None


class TimedRecorder:
    """Charges every recorder call to the timer's 'recording' stage."""

    def __init__(self, recorder, timer: StageTimer) -> None:
        self._recorder, self._timer = recorder, timer

    def __getattr__(self, name: str) -> Callable[..., None]:
        method = getattr(self._recorder, name)

        def timed(*a, **k):
            with self._timer.stage("recording"):
                return method(*a, **k)
        return timed


APPROACH_SAMPLES = 8  # configurations per segment of the approach checked for clearance (1.6 cm of a 13 cm approach)


def twins_dropped(cands: list[Candidate], cut_keypoints_world: np.ndarray, gate_m: float,
                  shoot_gate_m: float = 0.0, ray_gate_m: float = 0.0) -> list[Candidate]:
    """The candidates left once the shoot whose fused keypoints are `cut_keypoints_world` (8, 3) has been cut:
    those whose pick point lies within `gate_m` of its fused pick point, or whose keypoints lie a median
    `shoot_distance_m` within `shoot_gate_m` of its fused keypoints, or (with the candidate's survey camera known)
    whose lines of sight from that camera pass a median `ray_distance_m` within `ray_gate_m` of them, are that shoot
    (a second survey placement of it) and are dropped; a test whose points are unknown drops nothing."""
    kp = np.asarray(cut_keypoints_world, float)
    p = kp[PICK_INDEX]

    def twin(c: Candidate) -> bool:
        near = bool(np.isfinite(p).all()) and float(np.linalg.norm(c.pick_world - p)) < gate_m
        if near or shoot_distance_m(c.keypoints_world, kp) < shoot_gate_m:  # NaN < x is False
            return True
        return c.view_origin_m is not None and ray_distance_m(c.keypoints_world, c.view_origin_m, kp) < ray_gate_m

    return [c for c in cands if not twin(c)]


def height_held(p: np.ndarray, origin: np.ndarray, stem: np.ndarray) -> np.ndarray:
    """p (3,) moved along `stem` (3,) onto the plane through `origin` (3,) across it: p's offset from origin
    without its component along the stem."""
    p, o, s = (np.asarray(x, float) for x in (p, origin, stem))
    return p - float((p - o) @ s) / float(s @ s) * s


def frame_truth(context: Mapping) -> list[dict]:
    """The oracle's ground-truth stream in an episode: the true shoots of the captured frame a context names,
    computed only when the oracle asks (ECS-Tea never does, so its frames cost no ground truth)."""
    truth = context["frame"].truth
    return truth.to_json() if truth is not None else []


class Episode:
    """Runs the state machine on one scene."""

    def __init__(self, config: EpisodeConfig, recorder=None, progress: Callable[[str, dict], None] | None = None,
                 scene: Scene | None = None):
        """`scene`: reuse a built scene of the same SceneConfig (it is reset first), else build one."""
        self.config = config
        self.timer = StageTimer()
        self.recorder = NullRecorder() if recorder is None else TimedRecorder(recorder, self.timer)
        self.progress = progress or (lambda state, info: None)
        cfg = config
        self.detector_name = resolve_detector(cfg.detector)
        # seeds 200-209 at 3 m/s: ECS-Tea harvests 42.3 % from the standoff view, 27.8 % from the pre-cut view
        # (its pick keypoint is too coarse at 0.22 m); the oracle 92.3 / 90.8 %, faster from the pre-cut view
        self.observe_pose = cfg.observe if cfg.observe != "auto" else (
            "standoff" if self.detector_name == "ecs-tea" else "precut")
        # the pick refiner is ECS-Tea's second stage: the oracle's keypoints are never refined
        self.refiner = (cfg.pick_refiner or None) if self.detector_name == "ecs-tea" else None
        with self.timer.stage("physics"):
            if scene is None:
                self.scene = Scene(cfg.scene)
            elif scene.config != cfg.scene:
                raise ConfigError("scene", "a built scene", "was built from another SceneConfig than this episode's")
            else:
                self.scene = scene
                scene.reset()
        sc = self.scene
        self.base = np.asarray(cfg.scene.arm.base_pos_m, float)
        with self.timer.stage("ik"):
            self.ik = ArmIK(cfg.scene.arm, sc.intrinsics.fovy_deg, cfg.ik)
        sc.set_arm_q(self.ik.nominal_q)
        self.controller = ArmController(sc, self.ik, cfg.controller, self.timer, on_tick=self._on_tick)
        # The servo's cut trigger: the arm's beams (none on an arm without beam sites: the servo times the cut as
        # without the sensor).
        self.cut_sensor = CutSensor(sc.arm_desc.beam_tip_range_m, sc.arm_desc.beam_across_m, cfg.cut_sensor_window_m,
                                    cfg.cut_sensor_trigger_m, cfg.cut_sensor_latency_s, cfg.blade_close_s,
                                    cfg.cut_sensor_wait_s, cfg.cut_sensor_steer_m, cfg.cut_sensor_steer_gain,
                                    cfg.cut_sensor_steer_max_m, cfg.cut_sensor_stem_width_m,
                                    cfg.cut_sensor_armed_m, cfg.cut_sensor_armed_past_middle) if (
            cfg.cut_sensor and cfg.approach == "servo" and sc.arm_desc.beam_sites) else None
        self.controller.reset_command()
        self.intr = Intrinsics.from_json(sc.intrinsics.to_json(cfg.scene.camera))
        self.camera = CameraModel.from_json(sc.intrinsics.to_json(cfg.scene.camera))
        detector = build_detector(self.detector_name, cfg.scene.seed, cfg.oracle_pixel_noise_px,
                                  cfg.oracle_miss_rate, truth=frame_truth,  # the oracle's ground-truth stream
                                  refiner=self.refiner, reference_depth_m=cfg.detector_reference_m,
                                  refine_full_res=cfg.detector_refine_full_res)
        self.rs_filter = None
        if cfg.localization.rule == "rs-temporal":
            from perception.rs_temporal import RsTemporalFilter

            self.rs_filter = RsTemporalFilter(self.intr, self.camera.rs_temporal_config(cfg.localization.rs_temporal))
        self.localizer = TargetLocalizer(detector, self.camera, cfg.localization, PICK_INDEX, self.rs_filter,
                                         self.timer.stage)
        self.frame_index = 0
        self._transfer_backoff = (0.0, 0.0)  # of the last transfer into an observation
        self.in_scope: list[int] = []  # (scoring) the station's in-scope shoot ids, set by `survey`
        self.dropped_reachable: dict[int, tuple[int, float]] = {}  # (scoring) see `_score_unreachable`
        self.station, self.offset = 0, np.zeros(3)  # the row station the base stands at, its offset from the first
        self.state = State.SURVEY

    # ------------------------------------------------------------------ helpers
    def _on_tick(self) -> None:
        self.recorder.tick(self.scene)

    def _geom_name(self, g: int) -> str:
        return mujoco.mj_id2name(self.scene.model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or f"geom{g}"

    def _set_state(self, state: State, **info) -> None:
        self.state = state
        self.controller.phase = state.value
        self.progress(state.value, info)

    def capture(self) -> Frame:
        with self.timer.stage("rendering"):
            frame = self.scene.capture()
        self.recorder.frame(frame, self.intr)
        self.frame_index += 1
        return frame

    @staticmethod
    def context(frame: Frame, index: int) -> dict:
        """What the detector gets beside the image: the frame index (and, for the oracle's ground-truth stream
        `frame_truth`, the captured frame; no detector reads it)."""
        return {"index": index, "frame": frame}

    def reacquire_gate_m(self) -> float:
        """Gate around the survey's pick point for re-acquiring a target: grows with the expected sway."""
        cfg = self.config
        return cfg.reacquire_gate_m + cfg.reacquire_gate_per_wind2_m * cfg.scene.wind.mean_speed_mps ** 2

    def _geom_obstacle(self, g: int, leaves: bool, leaf_boxes: bool = False) -> Obstacle | None:
        """A static copy of tree geom g where it is now: a capsule as itself; a leaf (with `leaves`) as the capsule
        along its bounding box's longest side, as thick as its half-width, or (`leaf_boxes`) as that bounding box;
        None for anything else."""
        m, d = self.scene.model, self.scene.data
        R = d.geom_xmat[g].reshape(3, 3)
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            axis = R[:, 2] * m.geom_size[g, 1]
            return Capsule(d.geom_xpos[g] - axis, d.geom_xpos[g] + axis, float(m.geom_size[g, 0]))
        if not (leaves and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH):
            return None
        c, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
        centre = d.geom_xpos[g] + R @ c
        if leaf_boxes:
            return Box(centre, R.copy(), half.copy())
        order = np.argsort(half)
        long_ax, radius = int(order[-1]), float(half[order[1]])
        axis = R[:, long_ax] * max(0.0, float(half[long_ax]) - radius)
        return Capsule(centre - axis, centre + axis, radius)

    def obstacles_near(self, p: np.ndarray, leaves: bool | None = None,
                       exclusion_m: float | None = None) -> list[Capsule]:
        """Static copies of the tree capsules (wood and stems; with `leaves` - default leaf_obstacles - the leaves
        as capsules) within obstacle_radius_m of p, except those that pass within `exclusion_m` (default
        obstacle_exclusion_m, meant for a pick point the blades must reach) of it."""
        m, cfg = self.scene.model, self.config
        leaves = cfg.leaf_obstacles if leaves is None else leaves
        exclusion_m = cfg.obstacle_exclusion_m if exclusion_m is None else exclusion_m
        out = []
        for g in self.scene.tree_geom_ids:
            if m.geom_contype[g] == 0:  # removed from the scene
                continue
            c = self._geom_obstacle(g, leaves)  # a capsule of its own (no box without leaf_boxes)
            if isinstance(c, Capsule) and exclusion_m < segment_point_distance(c.p0, c.p1, p) < cfg.obstacle_radius_m:
                out.append(c)
        return out

    def approach_obstacles(self, pick: np.ndarray) -> list[Obstacle]:
        """What the approach to `pick` is checked against: static copies of the tree geoms within obstacle_radius_m
        of it, the leaves as their (thin) bounding boxes, except the geoms of the shoot being cut (the one whose
        stem passes within obstacle_exclusion_m of the pick point: its leaves go with the cut) and, as for the IK,
        the wood and stems that pass that close (the twig carrying the shoot: the blades must reach the pick point
        beside it)."""
        m, sc, cfg = self.scene.model, self.scene, self.config
        copies = []  # (geom, its static copy) of every geom still on the tree
        for g in sc.tree_geom_ids:
            o = self._geom_obstacle(g, True, leaf_boxes=True) if m.geom_contype[g] != 0 else None
            if o is not None:
                copies.append((int(g), o))
        near = {g: segment_point_distance(o.p0, o.p1, pick) for g, o in copies if isinstance(o, Capsule)}
        own = {int(sc.geom_shoot[g]) for g, d in near.items() if sc.geom_shoot[g] >= 0 and d < cfg.obstacle_exclusion_m}
        kept = [o for g, o in copies if int(sc.geom_shoot[g]) not in own
                and obstacle_distance_m(o, pick) < cfg.obstacle_radius_m
                and not near.get(g, math.inf) <= cfg.obstacle_exclusion_m]
        sway_m = cfg.approach_leaf_sway_per_wind2_m * cfg.scene.wind.mean_speed_mps ** 2
        if sway_m > 0:
            downwind = cfg.scene.wind.direction()
            kept = [swept_box(o, downwind, sway_m) if isinstance(o, Box) else o for o in kept]
        return kept

    def _gt_index(self, shoot_id: int | None, pick_est: np.ndarray) -> int | None:
        """Scene index of the shoot a target is (oracle id, else the nearest true pick point still on the tree
        within TRUTH_MATCH_M)."""
        if shoot_id is not None:
            hit = np.flatnonzero(self.scene.shoot_ids == shoot_id)
            return int(hit[0]) if hit.size else None
        if not np.isfinite(pick_est).all():
            return None
        dist = np.linalg.norm(self.scene.keypoints_world()[:, PICK_INDEX] - pick_est, axis=1)
        dist[self.scene.removed] = np.inf
        i = int(np.argmin(dist))
        return i if dist[i] < TRUTH_MATCH_M else None

    def _no_shoot_note(self, cand: Candidate) -> str:
        """Why no true shoot matched a candidate (scoring only; `harvest.results.no_shoot_note`)."""
        sc = self.scene
        picks = sc.keypoints_world()[:, PICK_INDEX]
        return no_shoot_note(cand.pick_world, cand.view_origin_m, picks[~sc.removed], picks[sc.removed],
                             TRUTH_MATCH_M)

    # ------------------------------------------------------------------ stages
    def survey_view(self, aim_m, q0: np.ndarray) -> IKResult:
        """Camera IK (from q0) for the survey view aimed at `aim_m`, one of survey_points_m: the first tree's
        point, moved with the base; the camera survey_standoff_m before it, looking from the base, upright."""
        aim = np.asarray(aim_m, float) + self.offset
        view = approach_axis(aim, self.base)
        with self.timer.stage("ik"):
            return self.ik.solve(aim - self.config.survey_standoff_m * view, view, q0=q0, site=self.ik.camera_site,
                                 up=np.array([0.0, 0.0, 1.0]))

    def survey(self) -> list[Candidate]:
        cfg = self.config
        found, frames = [], []
        for aim in cfg.survey_points_m:
            res = self.survey_view(aim, self.controller.q_cmd)
            if not res.converged:
                continue
            self.controller.move_joints(res.q)
            self.controller.settle_camera()
            frame = self.capture()
            frames.append(frame)
            dets = self.localizer.detect(frame.rgb, self.context(frame, self.frame_index))
            self.recorder.detections(dets)
            for det in dets:
                kw = single_frame_world(self.camera, frame.depth_z16, frame.T_world_camera, det.keypoints_px,
                                        cfg.localization)
                found.append((det, kw, frame.T_world_camera[:3, 3].copy()))
        cands = merge_candidates(found)
        # Scope (scoring only): shoots whose true pick point some survey view saw and the arm can reach.
        # Its IK restarts draw from a stream of their own, so scoring never changes the arm's later motions.
        score_rng = np.random.default_rng(np.random.SeedSequence([cfg.ik.seed, 0x5C0E]))
        seen = np.zeros(len(self.scene.shoot_ids), bool)
        for f in frames:
            seen |= f.scored_truth().visibility[:, PICK_INDEX] > 0
        self.in_scope = []
        for i in np.flatnonzero(seen):
            if self._reaches_truth(frames[0].scored_truth().keypoints_world[i], False, score_rng):
                self.in_scope.append(int(self.scene.shoot_ids[i]))
        # shoot ids (the detector's, else the scorer's match: a scene index, mapped to its id) of the candidates
        # the score rule lets become targets: a shoot seen only below it is one the survey missed (since session 25;
        # before, such a shoot left the count)
        self.survey_hits = {c.shoot_id_hint if c.shoot_id_hint is not None else
                            (None if (g := self._gt_index(None, c.pick_world)) is None else int(self.scene.shoot_ids[g]))
                            for c in cands if worth_a_target(c, cfg.min_score, cfg.min_score_one_view)}
        return cands

    def _plan(self, pick: np.ndarray, stem: np.ndarray | None, with_obstacles: bool = True,
              rng: np.random.Generator | None = None, standoff: bool | None = None,
              first_turn_deg: float | None = None):
        """IK for the pre-cut and cut poses of a pick point (and, with `standoff` - default: when the episode
        observes from there - the camera's standoff observation pose), or None if any is unreachable
        (restarts draw from `rng`, default the arm IK's own stream).

        With obstacles, the approach axis is turned about the stem (about the vertical when it is unknown) by each
        of approach_turns_deg in turn, the axis from the base (turn 0) first; if that is unreachable, so is the
        point (the turns seek clearance, not reach); else the first reachable turn whose approach (the joint path
        from the observation pose, with `standoff`, through the pre-cut pose to the cut) comes no more than
        approach_max_intrusion_m inside approach_clearance_m of `approach_obstacles` (sim.ik.ClearanceModel) is
        taken, or the reachable one that intrudes least; a turn whose transfer from the current command turns a
        joint more than approach_turn_extra_rad beyond turn 0's is not taken (the transfer itself is checked by
        `transfer`). With `first_turn_deg` (re-planning for the fused point where the arm stands) only that turn
        is tried. Without obstacles (the scorer's scope) only the axis from the base is tried."""
        cfg = self.config
        standoff = self.observe_pose == "standoff" if standoff is None else standoff
        axis0 = approach_axis(pick, self.base, stem)
        known = stem is not None and np.all(np.isfinite(stem)) and np.linalg.norm(stem) > 0
        # Tool y along the stem, pointing down it: the same wrist roll as the upright camera views.
        up = -np.asarray(stem, float) if known else np.array([0.0, 0.0, -1.0])
        pivot = np.asarray(stem, float) if known else np.array([0.0, 0.0, 1.0])
        if first_turn_deg is None:
            first = [0.0]
            turns = first + [t for t in cfg.approach_turns_deg if t != 0.0] if with_obstacles else first
        else:  # re-planning where the arm stands: its own turn only, never a swing round to another
            first = turns = [float(first_turn_deg)]
        with self.timer.stage("ik"):
            self.ik.set_obstacles(self.obstacles_near(pick) if with_obstacles else [])
            clear = (ClearanceModel(cfg.scene.arm, self.approach_obstacles(pick), cfg.approach_clearance_m,
                                    self.ik.fovy_deg)
                     if with_obstacles and cfg.approach_clearance_m > 0 and len(turns) > len(first) else None)
            best = None
            for turn in turns:
                if best is None and turn not in first:  # unreachable along the base's axis: no search for clearance
                    return None
                axis = axis_rotation(pivot, math.radians(turn)) @ axis0
                plan = self._solve_plan(pick, axis, up, standoff, rng)
                if plan is None:
                    continue
                plan["turn_deg"] = float(turn)
                if clear is None:
                    return plan
                q = ([plan["q_obs"]] if standoff else []) + [plan["q_pre"], plan["q_cut"]]
                span = float(np.max(np.abs(q[0] - self.controller.q_cmd)))
                if turn == 0.0:
                    span0 = span
                elif span > span0 + cfg.approach_turn_extra_rad:
                    continue
                plan["intrusion_m"] = clear.path_intrusion_m(q, APPROACH_SAMPLES)
                if best is None or plan["intrusion_m"] < best["intrusion_m"]:
                    best = plan
                if plan["intrusion_m"] <= cfg.approach_max_intrusion_m:
                    break
        return best

    def _replan(self, pick: np.ndarray, turn_deg: float, stems: tuple[np.ndarray | None, ...],
                standoff: bool | None = None) -> dict | None:
        """`_plan` where the arm stands: on the turn it stands on first (so the approach does not swing round), with
        each of `stems` in turn, then on the base's axis; None if none is reachable."""
        for t in dict.fromkeys([turn_deg, 0.0]):
            for stem in stems:
                plan = self._plan(pick, stem, standoff=standoff, first_turn_deg=t)
                if plan is not None:
                    return plan
        return None

    def _solve_plan(self, pick: np.ndarray, axis: np.ndarray, up: np.ndarray, standoff: bool,
                    rng: np.random.Generator | None) -> dict | None:
        """The poses of one approach axis (IK from the current command), or None if one is unreachable."""
        cfg = self.config
        q0 = self.controller.q_cmd
        plan = {"axis": axis, "up": up}
        if standoff:
            obs = self.ik.solve(pick - cfg.standoff_m * axis, axis, q0=q0, site=self.ik.camera_site,
                                up=np.array([0.0, 0.0, 1.0]), rng=rng)
            if not obs.converged:
                return None
            plan["q_obs"] = q0 = obs.q
        pre = self.ik.solve(pick - cfg.precut_offset_m * axis, axis, q0=q0, up=up, rng=rng)
        if not pre.converged:
            return None
        # the approach is a continuous move from the pre-cut pose: a cut pose only another IK branch reaches
        # (a restart's answer) is one the approach cannot get to (session 24: it ends at the elbow's singularity)
        cut = self.ik.solve(pick, axis, q0=pre.q, up=up, rng=rng, restarts=False)
        if not cut.converged:
            return None
        plan.update(q_pre=pre.q, q_cut=cut.q)
        return plan

    def _localize(self, frames: list[Frame], predicted_world: np.ndarray, gate_m: float) -> Localization:
        """The one pipeline on the last captured `frames` for the target predicted at `predicted_world`."""
        first = self.frame_index - len(frames) + 1
        return self.localizer.localize(
            [f.rgb for f in frames], np.stack([f.depth_z16 for f in frames]),
            np.stack([f.T_world_camera for f in frames]), np.array([f.t for f in frames]),
            [{**self.context(f, first + i), "target_depth_m": float((predicted_world - f.T_world_camera[:3, 3])
                                                                    @ f.T_world_camera[:3, 2])}
             for i, f in enumerate(frames)], predicted_world, gate_m)

    def _observe_scores(self, loc: Localization, frames: list[Frame], gate_px: float = 8.0) -> list[float]:
        """Per observed frame, the score of the detection `associate` takes for the target's tracked pick pixel
        within `gate_px` (NaN where the track or such a detection is missing): how sure the detector is of the
        target from the observation pose (the localizer's kept detections: the detector is not run again)."""
        first = self.frame_index - len(frames) + 1
        out = []
        for i in range(len(frames)):
            # a lost track's pixel (every frame of a missed target) is NaN: no distance passes the gate
            det = associate(self.localizer.cached(first + i) or [], loc.tracks_px[PICK_INDEX, i], gate_px, PICK_INDEX)
            out.append(float("nan") if det is None else float(det.score))
        return out

    def _servo_goal(self, loc: Localization, frames: list[Frame], pick: np.ndarray) -> Callable[[float | None],
                                                                                              np.ndarray]:
        """The goal the servoed approach asks every control tick with the time left on its path: while the pick
        point is beyond the camera's minimum depth range and servo_min_depth_m, and projects servo_frame_margin_px
        inside the image (both from where the camera is at that tick), a new frame per tick re-fuses the last N
        frames (the same pipeline, the target re-acquired in a tight gate); the goal is the pick point predicted at
        the cut, from the last fused state and the window's mean, over the time from the last frame to the cut."""
        cfg = self.config
        lc = cfg.localization
        state: dict[str, Any] = {"p": pick.copy(), "mean": np.asarray(loc.mean_world[PICK_INDEX], float), "t": frames[-1].t}
        if not np.isfinite(state["mean"]).all():
            state["mean"] = pick.copy()
        window = list(frames[-lc.frames:])
        min_z = max(cfg.scene.camera.min_z_m + 0.01, cfg.servo_min_depth_m)
        # the observed stem: a re-fusion keeps its height along it, where the stem is known and lies mostly across
        # the view (along the view it would carry the fused depth error)
        stem = loc.keypoints_world[LEAF3_NODE] - pick
        n = float(np.linalg.norm(stem))
        held = (cfg.servo_hold_height and np.isfinite(n) and n > 1e-3
                and abs(float(stem @ frames[-1].T_world_camera[:3, 2])) < 0.7 * n)

        def across(p: np.ndarray) -> np.ndarray:
            return height_held(p, pick, stem) if held else p
        speed = cfg.controller.approach_speed_m_s
        margin = cfg.servo_frame_margin_px

        def in_view(p: np.ndarray, T: np.ndarray) -> bool:
            return margin < 0 or in_image(self.scene.intrinsics, T, p, margin)

        def goal(remaining_s: float | None) -> np.ndarray:
            T = self.scene.camera_pose()  # where a frame captured now would be taken from
            if float((state["p"] - T[:3, 3]) @ T[:3, 2]) > min_z and in_view(state["p"], T):
                window.append(self.capture())
                del window[0]
                new = self._localize(window, state["p"], self.reacquire_gate_m())
                p, m = new.keypoints_world[PICK_INDEX], new.mean_world[PICK_INDEX]
                if np.isfinite(p).all() and np.linalg.norm(p - state["p"]) < self.reacquire_gate_m():
                    state.update(p=across(p), mean=across(m if np.isfinite(m).all() else p), t=window[-1].t)
            if remaining_s is None:  # before the path is planned: its min-jerk duration to the current estimate
                remaining_s = 1.875 * float(np.linalg.norm(state["p"] - self.controller.cutter_pos())) / speed
            horizon = self.scene.time + remaining_s - state["t"]
            self._servo_pick = predict_reverting(state["p"], state["mean"], horizon, cfg.servo_revert_s)
            return self._servo_pick

        return goal

    def _unreachable_note(self, truth: np.ndarray, pick: np.ndarray) -> str:
        """Why no plan reaches the fused point `pick`: the true point out of reach too (the scorer's check, own IK
        stream), a localization error that moved the point out of reach, or the edge of reach
        (`harvest.results.out_of_reach_note`)."""
        if not np.isfinite(truth).all():  # not a shoot: nothing to compare with (stop() says so)
            return "out of reach"
        return out_of_reach_note(float(np.linalg.norm(pick - truth[PICK_INDEX])) * 1000,
                                 self.config.localization_tolerance_m * 1000,
                                 self._true_pick_reachable(truth, 0x0A7E, self.frame_index))

    def _reaches_truth(self, truth: np.ndarray, with_obstacles: bool, rng: np.random.Generator) -> bool:
        """Scoring only: whether a plan reaches a true shoot's pick point (keypoints (8, 3)): along its true stem,
        or else as the robot's selection plans, with an upright stem (since session 27: before, the true stem
        alone, which left out of scope 18 shoots over 20 seeds that the robot's plan reaches, 16 of them cut)."""
        pick = truth[PICK_INDEX]
        return (self._plan(pick, truth[LEAF3_NODE] - pick, with_obstacles=with_obstacles, rng=rng) is not None
                or self._plan(pick, None, with_obstacles=with_obstacles, rng=rng) is not None)

    def _true_pick_reachable(self, truth: np.ndarray, *stream: int) -> bool:
        """Scoring only: whether the scorer's plan (obstacles; `_reaches_truth`) reaches a true shoot's pick point;
        its IK restarts draw from a stream of their own keyed by `stream`, so scoring never changes the arm's later
        motions."""
        rng = np.random.default_rng(np.random.SeedSequence([self.config.ik.seed, *stream]))
        return self._reaches_truth(truth, True, rng)

    def select(self, cands: list[Candidate]) -> tuple[Candidate, dict] | None:
        cfg = self.config
        start = self.controller.cutter_pos() if cfg.target_order == "cutter" else self.base
        order = sorted((c for c in cands if worth_a_target(c, cfg.min_score, cfg.min_score_one_view)),
                       key=lambda c: (float(np.linalg.norm(c.pick_world - start)), -c.score))
        for c in order:
            plan = self._plan(c.pick_world, None)  # a single-frame stem direction is too noisy to plan with ...
            if plan is None and cfg.select_with_stem and c.stem_dir is not None:  # ... but may be what reaches it
                plan = self._plan(c.pick_world, c.keypoints_world[LEAF3_NODE] - c.pick_world)
            cands.remove(c)
            if plan is not None:
                return c, plan
            self.unreachable += 1
            self._score_unreachable(c)
        return None

    def _score_unreachable(self, cand: Candidate) -> None:
        """Scoring only: a candidate dropped as out of reach that is an in-scope true shoot whose true pick point
        the arm can reach (`_true_pick_reachable`) was lost to the survey's placement; it is kept in
        `dropped_reachable` (shoot id -> scene index, the survey point's error in mm) and counted as a lost target
        unless another candidate of it becomes a target."""
        g = self._gt_index(cand.shoot_id_hint, cand.pick_world)
        if g is None:
            return
        sid = int(self.scene.shoot_ids[g])
        if sid not in self.in_scope or sid in self.dropped_reachable:
            return
        truth = self.scene.keypoints_world()[g]
        if self._true_pick_reachable(truth, 0x5E1E, self.frame_index, sid):
            self.dropped_reachable[sid] = (g, float(np.linalg.norm(cand.pick_world - truth[PICK_INDEX])) * 1000)

    def transfer(self, q_goal: np.ndarray) -> TransferPath:
        """Joint moves from the command to q_goal along `harvest.transfer.clear_transfer`'s path, checked against
        static copies of the leaves, wood and stems near the cutter's start and goal (transfer_clearance_m)."""
        cfg, ctl = self.config, self.controller
        q_goal = np.asarray(q_goal, float)
        path = TransferPath((q_goal,), 0.0, 0.0, (0.0, 0.0))
        if cfg.transfer_clearance_m > 0:
            with self.timer.stage("ik"):
                ends = (self.ik.site_pose(ctl.q_cmd)[0], self.ik.site_pose(q_goal)[0])
                near = {(*np.round(c.p0, 6), *np.round(c.p1, 6)): c for p in ends  # each capsule once
                        for c in self.obstacles_near(p, leaves=True, exclusion_m=cfg.transfer_exclusion_m)}
                clear = ClearanceModel(cfg.scene.arm, list(near.values()), cfg.transfer_clearance_m, self.ik.fovy_deg)
                path = clear_transfer(self.ik, clear, ctl.q_cmd, q_goal, cfg.transfer_backoffs_m,
                                      cfg.transfer_max_intrusion_m)
        for q in path.waypoints:
            ctl.move_joints(q)
        self._transfer_backoff = path.backoff_m
        return path

    def observe(self, q_obs: np.ndarray) -> list[Frame]:
        """Move the camera to `q_obs`, wait until it has (nearly) stopped, and capture N frames at the camera rate."""
        cfg = self.config
        self.transfer(q_obs)
        self.controller.settle_camera()
        fps = cfg.scene.camera.fps
        t0 = self.scene.time
        frames = []
        for k in range(cfg.localization.frames):
            self.controller.advance_to(t0 + k / fps)
            frames.append(self.capture())
        return frames

    def attempt(self, cand: Candidate, plan: dict, retries: int | None = None,
                since: tuple[float, int, int, int] | None = None) -> TargetResult:
        """Observe, localize, approach and cut one candidate. `retries` (default cut_retries): how many more times
        a sensed cut that saw no stem in the mouth may back off and try again; `since`: (start time, contact
        events, contact-log and target-contact-log lengths) of the first try, so a retry's result covers
        the whole attempt."""
        cfg = self.config
        sc = self.scene
        retries = cfg.cut_retries if retries is None else retries
        ctl = self.controller
        t_start, contacts0, log0, tlog0 = since or (sc.time, ctl.contact_events, len(ctl.contact_log),
                                                    len(ctl.target_contact_log))
        gate_m = self.reacquire_gate_m()
        servo = cfg.approach == "servo"
        at_precut = self.observe_pose == "precut"
        # Contacts with the target shoot itself (its leaves against the blades) are not arm-tree contacts; which
        # shoot the candidate is comes from the scorer (the detector's id, else the nearest true pick point).
        g0 = self._gt_index(cand.shoot_id_hint, cand.pick_world)
        self.controller.ignore_geoms[:] = (sc.geom_shoot == g0) if g0 is not None else False
        self._set_state(State.OBSERVE)
        frames = self.observe(plan["q_pre"] if at_precut else plan["q_obs"])
        self._set_state(State.LOCALIZE)
        loc = self._localize(frames, cand.pick_world, gate_m)
        if at_precut and not np.isfinite(loc.keypoints_world[PICK_INDEX]).all():
            # The close pre-cut view can miss the pick point (out of the image, occluded): look again from the
            # standoff pose, then transfer to the pre-cut pose.
            far = self._plan(cand.pick_world, None, standoff=True, first_turn_deg=plan["turn_deg"])
            if far is not None:
                at_precut = False
                self._set_state(State.OBSERVE)
                frames = self.observe(far["q_obs"])
                self._set_state(State.LOCALIZE)
                loc = self._localize(frames, cand.pick_world, gate_m)
        det = loc.detection
        gi = self._gt_index(det.shoot_id if det is not None else cand.shoot_id_hint,
                            loc.keypoints_world[PICK_INDEX] if loc.detected else cand.pick_world)
        if gi is None:  # a fused point off every shoot: the target is the shoot the robot went for (the survey's
            gi = g0  # match; since session 27, before a true shoot localized far off was scored as no shoot)
        gt = frames[-1].scored_truth().keypoints_world[gi] if gi is not None else np.full((8, 3), np.nan)
        err = keypoint_errors_mm(loc.keypoints_world * 1000, gt * 1000)
        res = TargetResult(shoot_id=int(sc.shoot_ids[gi]) if gi is not None else None, detected=loc.detected,
                           keypoints_est_world_m=loc.keypoints_world, keypoints_gt_world_m=gt,
                           keypoint_error_mm=err, pick_error_mm=float(err[PICK_INDEX]), rule_used=loc.rule_used,
                           frames_used=[int(x) for x in loc.frames_used], sigma_m=[float(x) for x in loc.sigma_m],
                           reported=loc.status != Status.NOT_REPORTED,
                           tree=int(sc.shoot_tree[gi]) if gi is not None else None, station=self.station,
                           survey_score=cand.score, survey_views=cand.views, observe_scores=self._observe_scores(loc, frames),
                           transfer_backoff_m=self._transfer_backoff)
        self.recorder.localization(loc, gt, frames)
        pick = loc.keypoints_world[PICK_INDEX]

        def stop(note: str) -> TargetResult:
            # a candidate no true shoot is near (neither its fused nor its survey point) was a false detection, or a
            # second survey placement of a shoot already cut
            res.note = note if gi is not None else f"{note}; {self._no_shoot_note(cand)}"
            res.cycle_time_s = sc.time - t_start
            self.controller.ignore_geoms[:] = False
            return res

        if not loc.detected:
            return stop("gate miss: no detection near the predicted position")
        if not np.isfinite(pick).all():
            return stop(loc.reason)
        # A different shoot would sit beside the surveyed one; the survey's depth error lies along its view's ray.
        by_ray = cfg.reacquire_gate_view == "survey" and cand.view_origin_m is not None
        if gate_offset_m(cand.pick_world, pick, frames[-1].T_world_camera[:3, 2],
                         cand.view_origin_m if by_ray else None) > gate_m:
            return stop("gate miss: the fused pick point left the re-acquisition gate")
        why = implausible_shoot(loc.keypoints_world, cfg.shoot_limits) if cfg.shoot_check else ""
        if why:
            res.rejected = True
            return stop(f"not cut, not a tea shoot by its 3-D size ({why})")
        stem = loc.keypoints_world[LEAF3_NODE] - pick
        stem = stem if np.isfinite(stem).all() and np.linalg.norm(stem) > 1e-4 else None
        replanned = self._replan(pick, plan["turn_deg"], stems=(stem, None), standoff=False)
        if replanned is None:
            return stop(self._unreachable_note(gt, pick))
        plan = replanned
        res.approach_turn_deg = plan["turn_deg"]
        self.controller.ignore_geoms[:] = (sc.geom_shoot == gi) if gi is not None else False
        self._set_state(State.PRECUT)
        if not at_precut:  # observed from the standoff pose: transfer to the pre-cut pose
            self.controller.move_joints(plan["q_pre"])
            if not servo:  # the servo's path starts from the command and its loop takes up the lag
                self.controller.settle()
        # else: at the survey estimate's pre-cut pose already; the approach path absorbs the difference to the
        # fused point's and arrives along its axis (approach_point)
        self._set_state(State.APPROACH)
        if servo:
            self.controller.move_tracking(self._servo_goal(loc, frames, pick), plan["axis"], up=plan["up"],
                                          hold_max_s=cfg.servo_hold_max_s, window_m=cfg.servo_window_m,
                                          sensor=self.cut_sensor, close_on_timeout=retries == 0)
            pick = self._servo_pick
            res.cut_trigger = self.controller.last_cut_trigger
            res.retries = cfg.cut_retries - retries
            if res.cut_trigger == "timeout" and retries > 0:  # no stem came into the mouth: blades still open
                return self._retry(cand, loc, pick, plan, retries, (t_start, contacts0, log0, tlog0), stop)
        else:
            self.controller.move_linear(pick, plan["axis"], up=plan["up"])
            self.controller.settle(at_m=pick)
        self._set_state(State.CUT)
        res.cut_attempted = True
        res.contacts = self.controller.contact_events - contacts0
        res.contact_events = [f"{phase}:{self._geom_name(a)}/{self._geom_name(b)}"
                              for phase, a, b in self.controller.contact_log[log0:]]
        res.target_contact_events = [f"{phase}:{self._geom_name(a)}/{self._geom_name(b)}"
                                     for phase, a, b in self.controller.target_contact_log[tlog0:]]
        if gi is not None:
            truth, cutter = sc.keypoints_world()[gi], self.controller.cutter_pos()
            res.cut_error_mm = float(np.linalg.norm(cutter - truth[PICK_INDEX]) * 1000)
            res.cut_along_stem_mm, res.cut_beside_stem_mm = cut_offset_mm(cutter, truth[PICK_INDEX], truth[LEAF3_NODE])
            res.cut_success = res.cut_error_mm <= cfg.cut_tolerance_m * 1000
            if not res.cut_success:
                res.note = cut_miss_note(res.cut_error_mm, res.pick_error_mm, cfg.localization_tolerance_m * 1000,
                                         shoot_parts_met(res.target_contact_events),
                                         (res.cut_along_stem_mm, res.cut_beside_stem_mm))
        else:
            res.note = self._no_shoot_note(cand)
        self.recorder.cut(sc, res)
        if res.cut_success and gi is not None:  # a cut counts only on a true shoot
            sc.remove_shoot(gi)
        self._retreat(pick, plan)
        res.cycle_time_s = sc.time - t_start
        return res

    def _retreat(self, pick: np.ndarray, plan: dict) -> None:
        """Back out `retreat_m` along the plan's approach axis from `pick`; contacts count for every shoot again."""
        cfg = self.config
        self._set_state(State.RETREAT)
        if cfg.retreat_m > 0:
            self.controller.move_linear(pick - cfg.retreat_m * plan["axis"], plan["axis"],
                                        cfg.controller.retreat_speed_m_s, up=plan["up"])
        self.controller.ignore_geoms[:] = False

    def _retry(self, cand: Candidate, loc: Localization, pick: np.ndarray, plan: dict, retries: int,
               since: tuple[float, int, int, int], stop: Callable[[str], TargetResult]) -> TargetResult:
        """Back off along the approach and attempt the target again from the servo's last estimate."""
        self._retreat(pick, plan)
        kp = np.where(np.isfinite(loc.keypoints_world), loc.keypoints_world, cand.keypoints_world)
        kp[PICK_INDEX] = pick
        again = dataclasses.replace(cand, keypoints_world=kp)
        replanned = self._replan(again.pick_world, plan["turn_deg"], stems=(None,))
        if replanned is None:
            return stop("no stem in the cutter's mouth within the wait, and no plan to try again")
        return self.attempt(again, replanned, retries - 1, since)

    # ------------------------------------------------------------------ run
    def go_to_station(self, k: int) -> tuple[float, int]:
        """Drive the base along the row's rail to tree k's station with the arm in its ready posture, and aim the
        IK at the base where it now stands; returns (simulated s on the way, arm-tree contact events on the way)."""
        sc = self.scene
        contacts0 = self.controller.contact_events
        self._set_state(State.TRAVEL, station=k)
        t0 = sc.time
        self.controller.move_joints(self.ik.nominal_q)
        self.controller.settle()
        self.controller.move_base(sc.station_rail_m(k))
        self.station, self.offset = k, sc.station_base_pos_m(k) - sc.station_base_pos_m(0)
        self.base = sc.base_pos_m()
        with self.timer.stage("ik"):
            self.ik = ArmIK(sc.arm_config_here(), sc.intrinsics.fovy_deg, self.config.ik)
        self.controller.ik = self.ik
        return sc.time - t0, self.controller.contact_events - contacts0

    def harvest_station(self, results: list[TargetResult], travel_s: float = 0.0,
                        travel_contacts: int = 0) -> StationResult:
        """Survey the tree in front of the base and work through its candidates, appending to `results`: at most
        `targets` attempts, none started `time_budget_s` after the arrival; then the in-scope shoots the survey
        missed."""
        cfg = self.config
        t_arrived = self.scene.time
        self.unreachable = 0
        self.dropped_reachable = {}
        self.rejected = 0
        duplicates = 0
        dropped_shoots: dict[int, int] = {}  # shoot id -> scene index of true shoots dropped as twins
        self._set_state(State.SURVEY)
        cands = self.survey()
        attempts = 0
        while attempts < cfg.targets and self.scene.time - t_arrived < cfg.time_budget_s:
            self._set_state(State.SELECT, attempted=attempts, candidates=len(cands))
            chosen = self.select(cands)
            if chosen is None:
                break
            r = self.attempt(*chosen)
            if r.rejected:  # the 3-D check spent no attempt; a refused true shoot still counts as a lost target
                self.rejected += 1
                if r.shoot_id is None:
                    continue
            else:
                attempts += 1
            results.append(r)
            if r.cut_success:  # (every gate at 0 drops nothing)
                kept = twins_dropped(cands, r.keypoints_est_world_m, cfg.duplicate_gate_m, cfg.duplicate_shoot_gate_m,
                                     cfg.duplicate_ray_gate_m)
                duplicates += len(cands) - len(kept)
                # scoring only: a dropped candidate that is a different true shoot still on the tree is a target
                # the twin rule lost (counted below unless another candidate of it is cut)
                for c in cands:
                    if c not in kept and (g := self._gt_index(c.shoot_id_hint, c.pick_world)) is not None:
                        dropped_shoots.setdefault(int(self.scene.shoot_ids[g]), g)
                cands[:] = kept
            self.progress("target", {"shoot_id": r.shoot_id, "pick_error_mm": r.pick_error_mm,
                                     "cut_success": r.cut_success, "attempted": attempts})
        targeted = {r.shoot_id for r in results}
        for sid, gi in dropped_shoots.items():
            if sid not in targeted:
                results.append(self._lost_unattempted(gi, "dropped as a twin of a cut shoot (a different shoot)"))
                targeted.add(sid)
        for sid, (gi, off_mm) in self.dropped_reachable.items():
            if sid not in targeted:
                results.append(self._lost_unattempted(gi, out_of_reach_note(off_mm, cfg.localization_tolerance_m * 1000,
                                                                            True, at_selection=True)))
                targeted.add(sid)
        # Shoots in scope that the survey never detected count as targets the robot missed.
        for sid in self.in_scope:
            if sid not in self.survey_hits and sid not in targeted:
                results.append(self._lost_unattempted(int(np.flatnonzero(self.scene.shoot_ids == sid)[0]),
                                                      "missed in the survey"))
        k = self.station
        return StationResult(k, cfg.scene.row.tree_seed(cfg.scene.tree, k), self.base.copy(), t_arrived, travel_s,
                             travel_contacts, len(self.in_scope), sum(1 for s in self.in_scope if s in self.survey_hits),
                             self.unreachable, self.rejected, duplicates)

    def _lost_unattempted(self, gi: int, note: str) -> TargetResult:
        """A target the robot never attempted, scene shoot gi (scoring): its true keypoints, nothing estimated."""
        sc = self.scene
        return TargetResult(int(sc.shoot_ids[gi]), False, np.full((8, 3), np.nan), sc.keypoints_world()[gi].copy(),
                            np.full(8, np.nan), float("nan"), ["none"] * 8, [0] * 8, [float("nan")] * 8, note=note,
                            tree=int(sc.shoot_tree[gi]), station=self.station)

    def run(self) -> EpisodeResult:
        """Every station of the row in turn (one tree: the one in front of the base): survey, harvest."""
        cfg = self.config
        self.recorder.static(self.scene, self.intr)
        results: list[TargetResult] = []
        stations = []
        for k in range(cfg.scene.row.count):
            stations.append(self.harvest_station(results, *(self.go_to_station(k) if k else ())))
        self._set_state(State.DONE)
        if self.rs_filter is not None:
            self.rs_filter.close()
        return EpisodeResult(cfg, results, sum(s.in_scope for s in stations), sum(s.survey_detected for s in stations),
                             sum(s.unreachable for s in stations), sum(s.rejected for s in stations),
                             sum(r.contacts for r in results), self.scene.time, self.timer.wall_s(),
                             self.timer.split(), dict(self.controller.budget.seconds), stations,
                             sum(s.duplicates for s in stations), self.scene.substeps_taken)


def run_episode(config: EpisodeConfig, recorder=None, progress=None, scene: Scene | None = None) -> EpisodeResult:
    """Run one episode on a new scene (closed afterwards) or on `scene` (reset first, left open)."""
    ep = Episode(config, recorder, progress, scene)
    try:
        return ep.run()
    finally:
        if scene is None:
            ep.scene.close()

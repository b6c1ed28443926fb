"""`EpisodeConfig`: everything that defines one harvest episode (scene, detector, localization, motion and scoring),
with its choices and the default survey views; validated declaratively, replayed from a report by `from_dict`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from harvest.controller import ControllerConfig
from harvest.survey import ShootLimits
from perception.checks import (
    Checked,
    Flag,
    Number,
    OneOf,
    Range,
    Seq,
    Text,
    fraction,
    integer,
    non_negative,
    positive,
    spec,
)
from perception.ecs_tea_detector import DEFAULT_REFINER_WEIGHTS
from perception.errors import ConfigError
from perception.pipeline import LocalizeConfig
from sim.config_dict import config_from_dict
from sim.ik import IKConfig
from sim.scene import SceneConfig

# Three rows 0.27 m apart: at 0.55 m a view spans about 0.42 m in height, so the rows overlap by more than a shoot
# and a shoot cut off at one view's edge is whole in the next, up to the canopy's top shoots (the previous two rows,
# 1.55 and 1.95 m, overlapped by 2 cm: docs/harvest.md "Survey views that overlap").
DEFAULT_SURVEY_POINTS_M: tuple[tuple[float, float, float], ...] = (
    (0.65, -0.22, 1.58), (0.65, 0.22, 1.58), (0.65, 0.22, 1.85), (0.65, -0.22, 1.85), (0.65, -0.22, 2.12),
    (0.65, 0.22, 2.12))


APPROACHES: tuple[str, ...] = ("open-loop", "servo")
MAX_TARGETS = 1000
OBSERVE_POSES: tuple[str, ...] = ("auto", "precut", "standoff")
TARGET_ORDERS: tuple[str, ...] = ("cutter", "base")

@dataclass(frozen=True)
class EpisodeConfig(Checked):
    """Everything that defines one episode (scene, detector, localization, motion and scoring)."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    detector: str = spec("ecs-tea", Text(), "ecs-tea (the shipped weights) or oracle (ground truth + pixel noise)")
    # on by default: 71.4 % against 44.7 % harvest at 3 m/s, seeds 600-619 (docs/harvest.md, "ECS-Tea with the pick refiner")
    pick_refiner: str = spec(str(DEFAULT_REFINER_WEIGHTS), Text(allow_empty=True),
                             "ECS-Tea's second stage: a pick-refiner weights file (teasim refiner) that re-places the "
                             "pick point and stem nodes from a full-resolution crop of each detection (default: the "
                             "shipped assets/weights/pick-refiner.pt; \"\": off; the oracle ignores it)")
    detector_reference_m: float = spec(0.0, Number(0.0, 10.0, unit="m"),
                                       "ECS-Tea: a target expected nearer than this is detected in its frame shrunk "
                                       "by depth / this (the shoot at the size it has from this distance); 0: off")
    detector_refine_full_res: bool = spec(True, Flag(), "... with the pick refiner on the full-resolution frame "
                                                        "(false: on the shrunk one)")
    oracle_pixel_noise_px: float = spec(1.0, non_negative("px", 100.0), "oracle keypoint noise std")
    oracle_miss_rate: float = spec(0.0, fraction(), "oracle: probability a detectable shoot is missed")
    localization: LocalizeConfig = field(default_factory=LocalizeConfig)
    targets: int = spec(10, integer(1, MAX_TARGETS), "K: attempts before the episode ends (in a row: per tree)")
    time_budget_s: float = spec(120.0, positive("s", 3600.0), "simulated seconds after which no target is started "
                                                              "(in a row: per tree, from the arrival at its station)")
    standoff_m: float = spec(0.35, positive("m", 3.0),
                             "camera distance of the separate observation pose (observe=standoff, fallback)")
    # observed from the pre-cut pose, the camera sees the pick point at about 0.22 m (beyond the D435i's 0.175 m)
    precut_offset_m: float = spec(0.12, positive("m", 1.0),
                                  "pre-cut pose: the cutter this far before the pick point along the approach")
    observe: str = spec("auto", OneOf(OBSERVE_POSES),
                        "precut: the N frames from the pre-cut pose (no transfer between observing and approaching); "
                        "standoff: a camera pose standoff_m away first, then a transfer to the pre-cut pose; auto: "
                        "standoff for ECS-Tea (which localizes better from 0.35 m), precut otherwise")
    retreat_m: float = spec(0.12, non_negative("m", 1.0), "back out this far along the approach after the cut (the "
                                                          "next transfer then starts outside the canopy)")
    cut_tolerance_m: float = spec(0.01, positive("m", 1.0), "a cut counts within this distance of the true pick point")
    localization_tolerance_m: float = spec(0.01, positive("m", 1.0), "a fused pick point counts within this distance")
    min_score: float = spec(0.3, fraction(), "survey candidates below this detector score are never targets "
                                           "(on ECS-Tea's flat F1 optimum at survey range: docs/model-card.md)")
    # Session 25: over 80 seeds (4900-5219, ECS-Tea, 3 m/s) the candidates that one survey view saw with a score
    # under 0.4 were 7 false candidates and 5 true shoots, none of them harvested (docs/harvest.md "Candidates that
    # one survey view saw").
    min_score_one_view: float = spec(0.4, fraction(), "... and those that only one survey view saw need at least "
                                                      "this score (agreeing views are evidence of a shoot)")
    # Off by default: session 25 (5400-5419, 3 m/s) ECS-Tea 3 shoots more, but the oracle's seed 5410 went unstable
    # (fixed in session 26 by the impact substeps); session 26 on fresh seeds 5600-5719 at 3 m/s: ECS-Tea 1 shoot
    # more in 2 more targets, the oracle the same shoots in 6 more targets (edge-of-reach shoots the re-plan then
    # cannot reach): docs/harvest.md "Impact substeps and select_with_stem again (session 26)"
    select_with_stem: bool = spec(False, Flag(), "a candidate whose survey point no approach from the base reaches is "
                                                "planned again along its survey stem (perpendicular to it, the wrist "
                                                "rolled to it) before it is dropped as out of reach")
    # off by default: a true shoot's fused leaf3 node can be centimetres off in depth; with ECS-Tea and the refiner
    # at 3 m/s (seeds 600-609) it refused 7 true shoots and harvested 64.4 % against 68.9 % without it
    shoot_check: bool = spec(False, Flag(), "a fused candidate whose 3-D size is not a tea shoot's is not cut")
    shoot_limits: ShootLimits = field(default_factory=ShootLimits)
    survey_points_m: tuple[tuple[float, float, float], ...] = spec(
        DEFAULT_SURVEY_POINTS_M, Seq(Seq(Number(unit="m"), 3), min_length=1), "aim points of the survey views")
    survey_standoff_m: float = spec(0.55, positive("m", 3.0), "camera distance of the survey views")
    obstacle_radius_m: float = spec(0.35, non_negative("m", 5.0), "branch copies within this distance of the target "
                                                                  "enter the IK")
    obstacle_exclusion_m: float = spec(0.03, non_negative("m", 1.0), "... except those this close to the pick point "
                                                                     "(the blades must reach it)")
    leaf_obstacles: bool = spec(False, Flag(), "leaves (capsules along their longest side) join the IK's obstacles")
    # Leaf-aware approach (docs/harvest.md "Approach turns round the leaves (session 19)"): the planner turns the
    # approach axis about the stem to the first turn whose approach (observation or pre-cut pose to the cut) keeps
    # clear of the leaves (as thin boxes), twigs and other shoots round the target (checked on sim.ik.ClearanceModel,
    # not as IK constraints, so no pose becomes unreachable). On by default since session 19: fresh seeds 4300-4319 at
    # 3 m/s, oracle 130/144 both ways, contact events 105 -> 82; ECS-Tea 121/150 -> 123/148, cycle 1.91 -> 1.84 s
    approach_turns_deg: tuple[float, ...] = spec((0.0, 20.0, -20.0, 40.0, -40.0),
                                                 Seq(Number(-90.0, 90.0, unit="deg"), min_length=1),
                                                 "turns of the approach axis about the stem, tried in this order "
                                                 "(0: from the arm base, always first; the scorer's reachability "
                                                 "uses 0 alone); [0] = no turns")
    approach_clearance_m: float = spec(0.01, non_negative("m", 0.5),
                                       "the planner takes the first turn whose approach comes no more than "
                                       "approach_max_intrusion_m inside this distance of the leaves (as thin "
                                       "boxes), twigs and other shoots round the pick point (else the least "
                                       "intruding reachable turn); 0 = the first reachable turn")
    approach_max_intrusion_m: float = spec(0.02, non_negative("m", 10.0),
                                           "summed over the approach's checked configurations (8 a segment)")
    approach_leaf_sway_per_wind2_m: float = spec(0.0, non_negative("m/(m/s)^2", 1.0),
                                                 "the approach's leaf boxes reach this x wind speed^2 further "
                                                 "downwind (a leaf swings into the path from upwind); 0 = static")
    # 0.3 -> 0.6 rad in session 21: turn 0 of a traced miss (ECS-Tea, seed 4913, shoot 5, 3 m/s) intruded 0.15 m
    # and its +-20 deg turns were refused for 0.30 and 0.36 rad more than turn 0's span; the blades then met a leaf
    # of the carrying twig 85 mm out and pushed the shoot 40 mm away (docs/harvest.md, session 21)
    approach_turn_extra_rad: float = spec(0.6, non_negative("rad", 10.0),
                                          "a turn is not taken if its transfer turns a joint more than this beyond "
                                          "turn 0's (a longer sweep through the canopy, a longer cycle)")
    # base by default. `cutter` (nearest the cutter where it stands: shorter transfers) shortened the cycle by 0.03-0.07 s
    # on fresh seeds 800-819, but harvested 114/122 against 120/123 at 3 m/s (oracle; 101 against 99 of 122 at 5 m/s,
    # ECS-Tea 60/79 against 56/78 on 900-909): the same over all cells, below the 95 % target at 3 m/s
    target_order: str = spec("base", OneOf(TARGET_ORDERS),
                             "which reachable candidate is the next target: the one nearest the cutter where it "
                             "stands (a short transfer), or the one nearest the arm base")
    # servo by default: with the cut sensor it harvests as open-loop at 3 m/s and more at 5 m/s (oracle, seeds 700-709:
    # 95.7 % both; 88.6 % against 67.1 %) and more with ECS-Tea at 3 m/s (seeds 600-619: 74.3 % against 71.4 %)
    approach: str = spec("servo", OneOf(APPROACHES),
                         "servo: sway-predicted goal (re-fused from new frames beyond servo_min_depth_m), the cut "
                         "sensor's beams close the blades; or open-loop: approach the point fused at the "
                         "observation, cut")
    servo_revert_s: float = spec(0.05, non_negative("s"), "servo: time constant of the mean-reverting sway prediction "
                                                          "over the time left to the cut (0 = the window mean)")
    # Session 17: over 0.5 s at 3 m/s the true pick point moves a median 0.5 mm (p90 1.8) along its own stem and 1.6-2
    # mm (p90 6.5) across it (runs/s17/sway_axis.py, seeds 1600-1602), while a re-fusion's pick keypoint hops 11-30 mm
    # between stem nodes (docs/harvest.md "Where the blades close on a missed cut")
    servo_hold_height: bool = spec(False, Flag(), "servo: a re-fusion moves the goal only across the observed stem; "
                                                  "its height along the stem stays the observation's")
    # Session 20: from the pre-cut pose in, the pick point leaves the image's lower edge (the camera rides above the
    # cutter) while it is still beyond min_z; the pick keypoint's track then slides up the thin stem (LK's aperture
    # problem on a line) and a re-fusion moves the goal 20-40 mm up the stem (docs/harvest.md, session 20)
    servo_frame_margin_px: float = spec(16.0, Number(-1.0, 200.0, unit="px"),
                                        "servo: re-fuse from a new frame only while the goal projects at least this "
                                        "far inside the image (-1: to min_z whatever the pixel)")
    # Session 22: nearer than 0.25 m ECS-Tea's keypoints are 14-68 px off (its training views are 0.25-0.65 m) and
    # its re-fusions cost 4 targets on 20 seeds; the oracle's cost none. The pre-cut pose sees the pick point at
    # about 0.21 m, so by default the servo's goal is the observation's prediction (docs/harvest.md, session 22)
    servo_min_depth_m: float = spec(0.25, Number(0.0, 2.0, unit="m"),
                                    "servo: re-fuse from a new frame only while the goal is at least this far "
                                    "along the camera's axis (and beyond the camera's min_z + 1 cm; 0: min_z only)")
    servo_window_m: float = spec(0.004, non_negative("m"), "servo: cut once the predicted pick point is this close ...")
    servo_hold_max_s: float = spec(0.2, non_negative("s"), "... or this long after the approach path ends")
    cut_retries: int = spec(1, integer(0, 5), "servo with the cut sensor: when the wait runs out with no stem in the "
                                              "mouth the blades stay open, the arm backs off and observes and "
                                              "approaches the target again, at most this many times (0: the blades "
                                              "close anyway)")
    # The sensed cut (docs/harvest.md "Sensed cut"): the camera is blind for the last 8 cm; the beams see the stem.
    cut_sensor: bool = spec(True, Flag(), "servo: wait at the goal and close the blades when the arm's cut-sensor beams "
                                          "(arm.cut_beam_*) see the stem in the mouth; an arm without beams cuts "
                                          "as with false (servo_window_m, servo_hold_max_s)")
    cut_sensor_window_m: tuple[float, float] = spec((-0.0045, 0.0015), Range(Number(-0.05, 0.05, unit="m")),
                                                    "cut sensor: a beam meeting a surface this far (min, max) from the "
                                                    "blade tips sees the stem in the mouth (negative: inside; the "
                                                    "default puts a 3 mm stem's axis within 3 mm of the tips)")
    cut_sensor_trigger_m: float = spec(0.0075, positive("m", 0.05), "cut sensor: beams this close to the blade axis "
                                                                  "(across the mouth) trigger the cut; the outer ones "
                                                                  "only steer")
    cut_sensor_steer_m: tuple[float, float] = spec((-0.015, 0.02), Range(Number(-0.1, 0.1, unit="m")),
                                                   "cut sensor: while it waits, the nearest surface a beam meets this "
                                                   "far (min, max) from the blade tips is taken for the stem and the "
                                                   "goal moves towards it ...")
    cut_sensor_steer_gain: float = spec(0.3, fraction(), "... this share of the way per control tick (0 = no "
                                                         "steering) ...")
    cut_sensor_steer_max_m: float = spec(0.02, non_negative("m", 0.1), "... and at most this far from where the "
                                                                       "servo aimed it")
    cut_sensor_stem_width_m: float = spec(0.003, non_negative("m", 0.05), "cut sensor: adjacent beams that meet one "
                                                                        "surface across more than this see a leaf, "
                                                                        "not a stem (the beams are 3 mm apart: a "
                                                                        "stem meets one or two)")
    cut_sensor_latency_s: float = spec(0.002, non_negative("s", 1.0), "cut sensor: from the state the beams saw to the "
                                                                      "close command (a photoelectric sensor's "
                                                                      "response and the controller's)")
    blade_close_s: float = spec(0.025, non_negative("s", 1.0), "cut sensor: from the close command to closed blades, "
                                                               "where the cut is scored")
    cut_sensor_armed_m: float = spec(0.02, non_negative("m", 0.5), "cut sensor: the beams may trigger the cut on the "
                                                                   "approach path already once the cutter is this "
                                                                   "near its goal (0: only in the wait after it)")
    cut_sensor_armed_past_middle: bool = spec(True, Flag(), "cut sensor: on the path, trigger only in the "
                                                              "window's inner half (the stem's axis past the tips)")
    cut_sensor_wait_s: float = spec(0.4, non_negative("s", 5.0), "cut sensor: longest wait for the beams after the "
                                                                 "approach path; then the blades close anyway")
    reacquire_gate_m: float = spec(0.025, positive("m"), "re-acquisition gate around the survey's pick point in "
                                                         "still air ...")
    reacquire_gate_per_wind2_m: float = spec(0.0025, non_negative("m"), "... plus this times the squared wind speed "
                                                                        "(drag, so sway, ~ U^2)")
    # session 21: the observation's axis put a survey depth error across the gate (oracle seed 5003 shoot 6, fused
    # 2.0 mm off, refused; ECS-Tea 5003 shoot 10): both then lie out of reach, which the survey's depth had hidden
    reacquire_gate_view: str = spec("survey", OneOf(("observation", "survey")),
                                    "the fused pick point must lie within the gate of the survey's across this "
                                    "view's line of sight: the observation's (its last frame's axis) or the "
                                    "survey's (the ray from the camera that placed the candidate through it, "
                                    "along which the survey's depth error lies)")
    # A shoot the survey placed twice (one view's depth on an occluding leaf puts it 3-8 cm nearer) is two candidates;
    # once it is cut, the other one can only be a gate miss on a shoot that is gone. Seeds 900-909/1200-1209 at 3 m/s
    # (ECS-Tea): 11 of the 14 gate misses were such twins, 1-27 mm from the cut shoot's fused pick point; every other
    # later candidate was at least 110 mm from it (docs/harvest.md "Twin candidates of a cut shoot").
    duplicate_gate_m: float = spec(0.03, non_negative("m"), "after a successful cut, the remaining survey candidates "
                                                            "within this distance of the cut shoot's fused pick point "
                                                            "are that shoot and are dropped (0 = keep them)")
    # The other kind of twin (session 16): one view put the pick point a stem node or two off (30-80 mm) while the
    # rest of the shoot sat on it. Survey-only replay of seeds 1600-1609/2100-2109 at 3 m/s (ECS-Tea): 11 such
    # pairs in 317 candidates, each a median 5-23 mm from its true shoot's keypoints; two different true shoots of
    # those 20 trees lie a median 115 mm or more apart (280 shoots).
    duplicate_shoot_gate_m: float = spec(0.05, non_negative("m"), "... or whose keypoints lie a median this close to "
                                                                  "the cut shoot's fused keypoints (0 = pick point "
                                                                  "only)")
    # The session-13 kind again, 51-72 mm off (session 16 traces, seeds 3301/3305/3404): one survey view put the whole
    # shoot too near or too far along its lines of sight, beyond both gates above. On since session 17: over 40 fresh
    # seeds at 3 m/s (ECS-Tea) it dropped one twin more (18 -> 19) and no true shoot.
    duplicate_ray_gate_m: float = spec(0.015, non_negative("m"), "... or whose keypoints lie a median this close to the "
                                                               "lines of sight of the candidate's survey view through "
                                                               "the cut shoot's fused keypoints (0 = off)")
    # Session 18 (harvest.transfer): the joint-space transfer into the observation swung the blades through the leaves
    # between two targets (oracle, 3 m/s, seeds 1600-1619: 73 of 105 contact events); it is checked against static
    # copies of the leaves, wood and stems near its two ends, and backed out where it intrudes. Dev seeds 1600-1619 at
    # 3 m/s: a 2 cm margin, 0.04 m and backoffs 6/12 cm left 10 transfer events, these settings 2 (docs/harvest.md).
    transfer_clearance_m: float = spec(0.03, non_negative("m", 0.5), "transfer into the observation: the margin "
                                                                     "kept from static copies of the leaves, wood "
                                                                     "and stems near its start and goal (0 = the "
                                                                     "joint-space line, unchecked)")
    transfer_max_intrusion_m: float = spec(0.02, non_negative("m"), "... a path whose summed intrusion into the "
                                                                    "margin (8 configurations a segment) is at "
                                                                    "most this counts as clear")
    transfer_exclusion_m: float = spec(0.03, non_negative("m", 1.0), "... leaving out those that pass this close to "
                                                                     "the cutter's start or goal (0: none left out)")
    transfer_backoffs_m: tuple[float, ...] = spec((0.06, 0.12, 0.18), Seq(Number(0.0, 0.5, unit="m"), min_length=1),
                                                  "... else the cutter backs out along its axis by one of these at "
                                                  "the start, the goal or both (the clear path with the smallest "
                                                  "joint span)")
    ik: IKConfig = field(default_factory=IKConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)

    def to_dict(self) -> dict:
        """Plain nested dict (JSON friendly): the report's `config`, replayed by from_dict."""
        return dataclasses.asdict(self)

    def check(self) -> None:
        """An ECS-Tea episode's refiner file exists (named before any scene is built)."""
        if self.detector == "ecs-tea" and self.pick_refiner and not Path(self.pick_refiner).is_file():
            raise ConfigError("pick_refiner", self.pick_refiner, 'no such file ("" turns the pick refiner off)')

    @classmethod
    def from_dict(cls, data: dict) -> EpisodeConfig:
        """The inverse of to_dict (also after JSON); unknown keys are errors that name their dotted path."""
        if isinstance(data, dict) and "pick_refiner" in data and data["pick_refiner"] is None:
            data = {**data, "pick_refiner": ""}  # records from before the refiner was on stored 'off' as null
        return config_from_dict(cls, data)

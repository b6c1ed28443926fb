"""What an episode returns (`TargetResult` per target, `StationResult` per tree of the row, `EpisodeResult`) and the
scorer's words for a lost target that point at the component (docs/harvest.md, "Why a target is lost")."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from harvest.episode_config import EpisodeConfig
from harvest.survey import gate_offset_m


@dataclass
class TargetResult:
    """One attempted target (or one in-scope shoot the survey missed)."""

    shoot_id: int | None
    detected: bool
    keypoints_est_world_m: np.ndarray  # (8, 3) NaN unknown
    keypoints_gt_world_m: np.ndarray  # (8, 3) at the localization instant
    keypoint_error_mm: np.ndarray  # (8,)
    pick_error_mm: float
    rule_used: list[str]
    frames_used: list[int]
    sigma_m: list[float]
    reported: np.ndarray = field(default_factory=lambda: np.zeros(8, bool))  # keypoints the detector gave
    cut_attempted: bool = False
    cut_error_mm: float = float("nan")
    cut_along_stem_mm: float = float("nan")  # the cutter site from the true pick point along the stem (+: up)
    cut_beside_stem_mm: float = float("nan")  # ... and its distance from the stem's axis (harvest.metrics.cut_offset_mm)
    cut_success: bool = False
    retries: int = 0  # sensed cuts retried because no stem came into the mouth (cut_retries)
    transfer_backoff_m: tuple[float, float] = (0.0, 0.0)  # the transfer into the observation backed out this far at
    # its (start, goal) to keep clear of the leaves (harvest.transfer; (0, 0): the joint-space line)
    approach_turn_deg: float = 0.0  # the approach axis turned this far about the stem from the base's (approach_turns_deg)
    cut_trigger: str | None = None  # the sensed cut: "beam" (the beams closed the blades), "timeout"; None without
    cycle_time_s: float = float("nan")
    contacts: int = 0
    rejected: bool = False  # the 3-D check refused it: no attempt spent (not a target unless it was a shoot)
    contact_events: list[str] = field(default_factory=list)  # "state:motion:geom/geom" of each, up to the cut
    target_contact_events: list[str] = field(default_factory=list)  # the same for the target shoot's own geoms
    note: str = ""
    tree: int | None = None  # the tree the true shoot grows on (scene.shoot_tree; None when no true shoot matched)
    station: int = 0  # the row station (= tree index) the arm's base stood at for this attempt
    survey_score: float = float("nan")  # the detector's score of the survey candidate
    survey_views: int = 0  # survey detections merged into the candidate (one a view); 0: not a survey candidate
    observe_scores: list[float] = field(default_factory=list)  # per observed frame: the score of the detection on
    # the target's tracked pick point (NaN: none there)


@dataclass
class StationResult:
    """One station of a row: the base's arrival there and that tree's survey and candidates (targets: see
    EpisodeResult.targets, by TargetResult.station)."""

    tree: int
    seed: int
    base_pos_m: np.ndarray  # (3,) where the base stood (measured after it arrived)
    arrived_s: float  # simulated time of the arrival (0 for the first station)
    travel_s: float  # simulated seconds of the drive there (0 for the first station)
    travel_contacts: int  # arm-tree contact events on the way
    in_scope: int
    survey_detected: int
    unreachable: int
    rejected: int
    duplicates: int = 0  # candidates dropped as twins of a shoot cut before (duplicate_gate_m)


@dataclass
class EpisodeResult:
    config: EpisodeConfig
    targets: list[TargetResult]
    in_scope: int  # shoots whose pick point the survey views saw (ground truth) and the arm can reach
    survey_detected: int  # of those, detected in the survey
    unreachable: int  # candidates dropped as unreachable
    rejected: int  # candidates the 3-D shoot check refused (not cut)
    contacts: int  # arm-tree contact events before cuts (target shoot's own geoms excluded)
    sim_s: float
    wall_s: float
    split_s: dict[str, float]
    split_sim_s: dict[str, float] = field(default_factory=dict)  # simulated s per "state:motion" (cycle budget)
    stations: list[StationResult] = field(default_factory=list)  # one per tree of the row, in the order visited
    duplicates: int = 0  # candidates dropped as twins of a shoot cut before (duplicate_gate_m)
    impact_substeps: int = 0  # physics substeps of the steps split for an arm impact (sim.substeps)


def out_of_reach_note(point_error_mm: float, tolerance_mm: float, true_reachable: bool,
                      at_selection: bool = False) -> str:
    """The scorer's note on a target lost as out of reach: the point the robot planned for (the fused one, or with
    `at_selection` the survey's) is point_error_mm from the true pick point; whether the scorer's own plan reaches
    the true one (`true_reachable`). Within tolerance_mm of it the loss is the planner's, not localization's:
    "out of reach at the edge" (the re-plan keeps its approach turn, the IK restarts from its own stream) or, at
    selection, the stem-less plan (an upright stem assumed) for the survey's point against the scorer's for the
    true one."""
    off = f"{point_error_mm:.1f} mm"
    close = bool(point_error_mm <= tolerance_mm)
    if at_selection:
        return (f"out of reach at selection (the survey's point, {off} from the true one, planned with an upright "
                "stem; the scorer's plan reaches the true one)" if close else
                f"out of reach at selection (the survey's point, {off} from the true one; the true one is reachable: "
                "a localization error)")
    if not true_reachable:
        return "out of reach (the true pick point is unreachable too)"
    return (f"out of reach at the edge (the fused pick point, {off} from the true one, on the re-plan's approach "
            "turn; the scorer's plan reaches the true one)" if close else
            f"fused pick point out of reach (the true one, {off} away, is reachable: a localization error)")


def no_shoot_note(survey_pick_m: np.ndarray, view_origin_m: np.ndarray | None, live_picks_m: np.ndarray,
                  cut_picks_m: np.ndarray, match_m: float) -> str:
    """The scorer's note on a candidate that matched no true shoot (scoring only): its survey point lies within
    match_m of a shoot cut before ("its shoot was cut before": a second placement of it); else, with the survey
    view's camera position, the true pick point on the tree (`live_picks_m` (S, 3)) nearest the survey's ray, if
    within match_m of it: the detection was a shoot the survey's depth placed off along the ray ("not a shoot
    where the survey placed it (a true pick point X mm from its survey ray, Y mm nearer/farther than the survey's
    depth)"); else "not a shoot (no true pick point within X mm)", a false detection."""
    p = np.asarray(survey_pick_m, float)
    if len(cut_picks_m) and np.isfinite(p).all() and np.linalg.norm(cut_picks_m - p, axis=1).min() < match_m:
        return "its shoot was cut before"
    if not (np.isfinite(p).all() and len(live_picks_m)):
        return "not a shoot"
    if view_origin_m is not None:
        o = np.asarray(view_origin_m, float)
        u = (p - o) / np.linalg.norm(p - o)
        ahead = [q for q in np.asarray(live_picks_m, float) if (q - o) @ u > 0]  # in front of the survey camera
        if ahead:
            off, q = min(((gate_offset_m(p, q, survey_origin_m=o), q) for q in ahead), key=lambda x: x[0])
            if off < match_m:
                dz = float((q - o) @ u - np.linalg.norm(p - o)) * 1000
                return (f"not a shoot where the survey placed it (a true pick point {off * 1000:.0f} mm from its "
                        f"survey ray, {abs(dz):.0f} mm {'farther' if dz > 0 else 'nearer'} than the survey's depth)")
    return f"not a shoot (no true pick point within {np.linalg.norm(live_picks_m - p, axis=1).min() * 1000:.0f} mm)"


def cut_miss_note(cut_error_mm: float, pick_error_mm: float, localization_tolerance_mm: float,
                  met_parts: Sequence[str] = (), along_beside_mm: tuple[float, float] | None = None) -> str:
    """The scorer's note on a missed cut: "cut missed (X mm)" when the fused pick point was within the
    localization tolerance of the true one (what moved is the stem or the arm), else "cut missed, fused point
    off (X mm; fused Y mm from the true pick point)": the cut went where localization put it (e.g. the depth
    of a leaf in front of the pick point), so the loss is localization's, not control's. `met_parts`: the target
    shoot's own leaves or bud that the arm touched before the cut (e.g. "leaf3"), named after the reason
    ("cut missed, the arm met its leaf3 (X mm)"). `along_beside_mm`: the cut's offset along and beside the true
    stem (`harvest.metrics.cut_offset_mm`), written after the error ("X mm: A mm up the stem, B mm beside it")."""
    met = f", the arm met its {' and '.join(met_parts)}" if met_parts else ""
    where = ""
    if along_beside_mm is not None and np.isfinite(along_beside_mm).all():
        along, beside = along_beside_mm
        where = f": {abs(along):.1f} mm {'up' if along >= 0 else 'down'} the stem, {beside:.1f} mm beside it"
    if np.isfinite(pick_error_mm) and pick_error_mm > localization_tolerance_mm:
        return (f"cut missed, fused point off{met} ({cut_error_mm:.1f} mm{where}; fused {pick_error_mm:.1f} mm from "
                f"the true pick point)")
    return f"cut missed{met} ({cut_error_mm:.1f} mm{where})"


def shoot_parts_met(events: Sequence[str]) -> list[str]:
    """The target shoot's leaves and bud (not its stem, which the blades must touch) in "state:motion:geom/geom"
    contact events of the arm with the target, sorted ("shoot3_leaf3" -> "leaf3")."""
    parts = set()
    for e in events:
        for name in e.rsplit(":", 1)[-1].split("/"):
            if name.startswith("shoot") and "_" in name:
                part = name.split("_", 1)[1]
                if not part.startswith("stem"):
                    parts.add(part)
    return sorted(parts)

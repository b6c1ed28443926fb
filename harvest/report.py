"""report.json of an episode: the fixed schema of docs/report-format.md, written atomically."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harvest.metrics import episode_metrics
from sim.recording import write_json_atomic

REPORT_KEYS: tuple[str, ...] = ("teasim_version", "status", "seed", "config", "targets", "metrics", "timing", "row")
STATUSES: tuple[str, ...] = ("complete", "unstable")  # unstable: the physics watchdog stopped the episode
TARGET_KEYS: tuple[str, ...] = ("shoot_id", "detected", "keypoints_est_world_m", "keypoints_gt_world_m",
                                "keypoint_error_mm", "pick_error_mm", "fusion", "cut", "cycle_time_s")
METRIC_KEYS: tuple[str, ...] = ("pck", "oks_mean", "pick_error_mm_median", "detection_rate",
                                "localization_success_rate", "harvest_success_rate", "cycle_time_s_mean",
                                "arm_tree_contacts")
# The counts of a tree of the row and of the whole row (`row.trees[k].counts`, `row.totals`): the row's are the sums
# of its trees'.
COUNT_KEYS: tuple[str, ...] = ("targets", "detected", "localized", "cuts_attempted", "cuts_successful",
                               "arm_tree_contacts", "in_scope_shoots", "survey_detected", "unreachable_candidates",
                               "rejected_candidates", "duplicate_candidates", "travel_arm_tree_contacts")
TREE_KEYS: tuple[str, ...] = ("tree", "seed", "station_base_pos_m", "arrived_s", "travel_s", "counts", "metrics")


def _num(x, digits: int = 6):
    """A JSON number, or None for NaN/inf."""
    if x is None:
        return None
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None


def _nested(a, digits: int = 6):
    arr = np.asarray(a, float)
    if arr.ndim == 0:
        return _num(arr, digits)
    return [_nested(x, digits) for x in arr]


def jsonable(obj):
    """Config dicts: tuples -> lists, numpy scalars -> Python."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def target_entry(t) -> dict:
    return {
        "shoot_id": t.shoot_id,
        "detected": bool(t.detected),
        "keypoints_est_world_m": _nested(t.keypoints_est_world_m, 7),
        "keypoints_gt_world_m": _nested(t.keypoints_gt_world_m, 7),
        "keypoint_error_mm": _nested(t.keypoint_error_mm, 4),
        "pick_error_mm": _num(t.pick_error_mm, 4),
        "fusion": {"rule_used": list(t.rule_used), "frames_used": [int(x) for x in t.frames_used],
                   "sigma_m": [_num(x, 7) for x in t.sigma_m]},
        "cut": {"attempted": bool(t.cut_attempted), "error_mm": _num(t.cut_error_mm, 4),
                "along_stem_mm": _num(t.cut_along_stem_mm, 4), "beside_stem_mm": _num(t.cut_beside_stem_mm, 4),
                "success": bool(t.cut_success), "trigger": t.cut_trigger, "retries": t.retries},
        "transfer_backoff_m": [_num(x, 4) for x in t.transfer_backoff_m],
        "approach_turn_deg": _num(t.approach_turn_deg, 2),
        "cycle_time_s": _num(t.cycle_time_s, 4),
        "arm_tree_contacts": int(t.contacts),
        "arm_tree_contact_events": list(t.contact_events),
        "target_contact_events": list(t.target_contact_events),
        "note": t.note,
        "tree": t.tree,
        "station": int(t.station),
        "scores": {"survey": _num(t.survey_score, 4), "survey_views": int(t.survey_views),
                   "observe": [_num(x, 4) for x in t.observe_scores]},
    }


def _counts(targets: list, tolerance_mm: float, in_scope: int, survey_detected: int, unreachable: int,
            rejected: int, travel_contacts: int, duplicates: int = 0) -> dict:
    picks = np.array([t.pick_error_mm for t in targets if t.detected], float)
    return {"targets": len(targets), "detected": sum(bool(t.detected) for t in targets),
            "localized": int(np.sum(picks < tolerance_mm)), "cuts_attempted": sum(bool(t.cut_attempted) for t in targets),
            "cuts_successful": sum(bool(t.cut_success) for t in targets),
            "arm_tree_contacts": sum(int(t.contacts) for t in targets), "in_scope_shoots": int(in_scope),
            "survey_detected": int(survey_detected), "unreachable_candidates": int(unreachable),
            "rejected_candidates": int(rejected), "duplicate_candidates": int(duplicates),
            "travel_arm_tree_contacts": int(travel_contacts)}


def _metrics(targets: list, tolerance_mm: float, contacts: int, in_scope: int, unreachable: int, rejected: int,
             duplicates: int = 0) -> dict:
    metrics = episode_metrics(targets, tolerance_mm, contacts)
    metrics["in_scope_shoots"] = in_scope
    metrics["unreachable_candidates"] = unreachable
    metrics["rejected_candidates"] = rejected
    metrics["duplicate_candidates"] = duplicates
    return {k: (_num(v) if isinstance(v, float) else v) for k, v in metrics.items()}


def row_entry(result) -> dict:
    """The report's `row`: per tree (its station, the base's arrival, its targets' counts and metrics) and the row's
    totals, counted over the whole episode (so that the sum of the trees' is a check, not a definition)."""
    tol = result.config.localization_tolerance_m * 1000
    trees = []
    for s in result.stations:
        mine = [t for t in result.targets if t.station == s.tree]
        trees.append({"tree": s.tree, "seed": s.seed, "station_base_pos_m": _nested(s.base_pos_m, 7),
                      "arrived_s": _num(s.arrived_s, 4), "travel_s": _num(s.travel_s, 4),
                      "counts": _counts(mine, tol, s.in_scope, s.survey_detected, s.unreachable, s.rejected,
                                        s.travel_contacts, s.duplicates),
                      "metrics": _metrics(mine, tol, sum(int(t.contacts) for t in mine), s.in_scope, s.unreachable,
                                          s.rejected, s.duplicates)})
    totals = _counts(result.targets, tol, result.in_scope, result.survey_detected, result.unreachable,
                     result.rejected, sum(s.travel_contacts for s in result.stations), result.duplicates)
    row = result.config.scene.row
    return {"count": row.count, "spacing_m": row.spacing_m, "trees": trees, "totals": totals}


def build_report(result, version: str) -> dict:
    """The report dict of an EpisodeResult."""
    cfg = result.config
    return {
        "teasim_version": version,
        "status": "complete",
        "seed": int(cfg.scene.seed),
        "config": jsonable(cfg.to_dict()),
        "targets": [target_entry(t) for t in result.targets],
        "metrics": _metrics(result.targets, cfg.localization_tolerance_m * 1000, result.contacts, result.in_scope,
                            result.unreachable, result.rejected, result.duplicates),
        "timing": {"wall_s": round(result.wall_s, 3), "sim_s": round(result.sim_s, 4),
                   "split_wall_s": {k: round(v, 3) for k, v in result.split_s.items()},
                   "split_sim_s": {k: round(v, 4) for k, v in result.split_sim_s.items()},
                   "impact_substeps": int(result.impact_substeps)},
        "row": row_entry(result),
    }


def unstable_report(config, error: Exception, version: str) -> dict:
    """The report of an episode the physics watchdog stopped: status 'unstable', the error, the config, no
    targets and no metrics (never a success)."""
    return {"teasim_version": version, "status": "unstable", "error": str(error), "seed": int(config.scene.seed),
            "config": jsonable(config.to_dict()), "targets": [], "metrics": None, "timing": None, "row": None}


def check_report(report: dict) -> None:
    """Raise ValueError naming the first key missing from the fixed schema."""
    for k in REPORT_KEYS:
        if k not in report:
            raise ValueError(f"report misses {k!r}")
    if report["status"] not in STATUSES:
        raise ValueError(f"status {report['status']!r} is not one of {STATUSES}")
    if report["status"] == "unstable":
        if not report.get("error"):
            raise ValueError("an unstable report needs its 'error'")
        return
    for i, t in enumerate(report["targets"]):
        for k in TARGET_KEYS:
            if k not in t:
                raise ValueError(f"targets[{i}] misses {k!r}")
    for k in METRIC_KEYS:
        if k not in report["metrics"]:
            raise ValueError(f"metrics misses {k!r}")
    for k in ("wall_s", "sim_s"):
        if k not in report["timing"]:
            raise ValueError(f"timing misses {k!r}")
    for i, tree in enumerate(report["row"]["trees"]):
        for k in TREE_KEYS:
            if k not in tree:
                raise ValueError(f"row.trees[{i}] misses {k!r}")
    for k in COUNT_KEYS:
        if k not in report["row"]["totals"]:
            raise ValueError(f"row.totals misses {k!r}")


def write_report(path: Path, report: dict) -> None:
    """Check the schema and write report.json atomically (temporary file + rename)."""
    check_report(report)
    write_json_atomic(Path(path), report)

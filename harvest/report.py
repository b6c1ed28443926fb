"""report.json of an episode: the fixed schema of docs/report-format.md, written atomically."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harvest.metrics import episode_metrics
from sim.recording import write_json_atomic

REPORT_KEYS: tuple[str, ...] = ("teasim_version", "status", "seed", "config", "targets", "metrics", "timing")
STATUSES: tuple[str, ...] = ("complete", "unstable")  # unstable: the physics watchdog stopped the episode
TARGET_KEYS: tuple[str, ...] = ("shoot_id", "detected", "keypoints_est_world_m", "keypoints_gt_world_m",
                                "keypoint_error_mm", "pick_error_mm", "fusion", "cut", "cycle_time_s")
METRIC_KEYS: tuple[str, ...] = ("pck", "oks_mean", "pick_error_mm_median", "detection_rate",
                                "localization_success_rate", "harvest_success_rate", "cycle_time_s_mean",
                                "arm_tree_contacts")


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
                "success": bool(t.cut_success)},
        "cycle_time_s": _num(t.cycle_time_s, 4),
        "arm_tree_contacts": int(t.contacts),
        "arm_tree_contact_events": list(t.contact_events),
        "note": t.note,
    }


def build_report(result, version: str) -> dict:
    """The report dict of an EpisodeResult."""
    cfg = result.config
    metrics = episode_metrics(result.targets, cfg.localization_tolerance_m * 1000, result.contacts)
    metrics["in_scope_shoots"] = result.in_scope
    metrics["unreachable_candidates"] = result.unreachable
    metrics["rejected_candidates"] = result.rejected
    return {
        "teasim_version": version,
        "status": "complete",
        "seed": int(cfg.scene.seed),
        "config": jsonable(cfg.to_dict()),
        "targets": [target_entry(t) for t in result.targets],
        "metrics": {k: (_num(v) if isinstance(v, float) else v) for k, v in metrics.items()},
        "timing": {"wall_s": round(result.wall_s, 3), "sim_s": round(result.sim_s, 4),
                   "split_wall_s": {k: round(v, 3) for k, v in result.split_s.items()},
                   "split_sim_s": {k: round(v, 4) for k, v in result.split_sim_s.items()}},
    }


def unstable_report(config, error: Exception, version: str) -> dict:
    """The report of an episode the physics watchdog stopped: status 'unstable', the error, the config, no
    targets and no metrics (never a success)."""
    return {"teasim_version": version, "status": "unstable", "error": str(error), "seed": int(config.scene.seed),
            "config": jsonable(config.to_dict()), "targets": [], "metrics": None, "timing": None}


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


def write_report(path: Path, report: dict) -> None:
    """Check the schema and write report.json atomically (temporary file + rename)."""
    check_report(report)
    write_json_atomic(Path(path), report)

"""Per-stage episode metrics, comparable with published tea-picking robots.

Rates are taken over `targets` (attempted shoots plus in-scope shoots the survey missed):

* detection_rate = detected / targets
* localization_success_rate = pick error < tolerance / detected
* cut_success_rate (end effector) = cut within tolerance / cuts attempted
* harvest_success_rate (overall) = successful cuts / targets

so that, as in Li et al. (2024), the overall rate is about the product of the stage rates.
"""

from __future__ import annotations

import math

import numpy as np

from perception.metrics3d import oks, pck, shoot_scale_mm

PCK_THRESHOLDS_MM: tuple[str, ...] = ("2", "5", "10", "20")

# Li et al. 2024 (field trial of a tea-picking robot), per stage.
LI_2024: dict[str, float] = {
    "detection_rate": 0.885,
    "localization_success_rate": 0.841,
    "cut_success_rate": 0.872,
    "harvest_success_rate": 0.613,
    "cycle_time_s_mean": 1.51,
}


def _rate(num: int, den: int) -> float | None:
    return None if den == 0 else num / den


def _finite_or_none(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def cut_offset_mm(cutter_m: np.ndarray, pick_m: np.ndarray, node_m: np.ndarray) -> tuple[float, float]:
    """Where a cut closed relative to the true stem (scoring only): (along, beside) in mm, `along` the signed
    distance of the cutter site from the true pick point along the stem's axis (+: up the stem, towards the leaf3
    node `node_m`; the lower stem is straight from the pick point to that node), `beside` its distance from the
    stem's axis line. A cut with the stem in the blade mouth but at the wrong height has a small `beside` and a
    large `along`."""
    c, p, n = (np.asarray(x, float) for x in (cutter_m, pick_m, node_m))
    axis = n - p
    length = float(np.linalg.norm(axis))
    if not (np.isfinite(c).all() and np.isfinite(axis).all()) or length == 0.0:
        return float("nan"), float("nan")
    v = c - p
    along = float(v @ axis) / length
    beside = float(np.linalg.norm(v - along * axis / length))
    return along * 1000.0, beside * 1000.0


def episode_metrics(targets: list, localization_tolerance_mm: float, contacts: int) -> dict:
    """The report's `metrics` block from TargetResults (rates are None when their denominator is 0)."""
    detected = [t for t in targets if t.detected]
    # PCK over the keypoints the detector reported (a NaN 3D estimate there is a failure).
    scored = np.concatenate([np.asarray(t.keypoint_error_mm, float)[np.asarray(t.reported, bool)] for t in detected]
                            ) if detected else np.zeros(0)
    pck_vals = pck(scored, [float(x) for x in PCK_THRESHOLDS_MM]) if scored.size else [None] * 4
    oks_vals = []
    for t in detected:
        gt = np.asarray(t.keypoints_gt_world_m, float) * 1000
        if np.isfinite(gt).all():
            oks_vals.append(float(oks(t.keypoint_error_mm, shoot_scale_mm(gt))))
    picks = np.array([t.pick_error_mm for t in detected], float)
    attempted = [t for t in targets if t.cut_attempted]
    cycles = [t.cycle_time_s for t in targets if t.cut_attempted and math.isfinite(t.cycle_time_s)]
    return {
        "pck": {k: (None if v is None else float(v)) for k, v in zip(PCK_THRESHOLDS_MM, pck_vals)},
        "oks_mean": float(np.mean(oks_vals)) if oks_vals else None,
        "pick_error_mm_median": _finite_or_none(float(np.nanmedian(picks))) if np.isfinite(picks).any() else None,
        "detection_rate": _rate(len(detected), len(targets)),
        "localization_success_rate": _rate(int(np.sum(picks < localization_tolerance_mm)), len(detected)),
        "cut_success_rate": _rate(sum(t.cut_success for t in attempted), len(attempted)),
        "harvest_success_rate": _rate(sum(t.cut_success for t in targets), len(targets)),
        "cycle_time_s_mean": float(np.mean(cycles)) if cycles else None,
        "arm_tree_contacts": int(contacts),
    }


def pick_pck(targets: list, threshold_mm: float = 10.0) -> float | None:
    """PCK of the pick point alone over detected targets (misses count as failures)."""
    picks = np.array([t.pick_error_mm for t in targets if t.detected], float)
    return None if picks.size == 0 else float(pck(picks, [threshold_mm])[0])


def comparison_rows(metrics: dict) -> list[tuple[str, str, str]]:
    """(metric, this episode, Li et al. 2024) rows for the terminal summary."""
    rows = []
    for key, ref in LI_2024.items():
        v = metrics.get(key)
        if key.endswith("_s_mean"):
            rows.append((key, "-" if v is None else f"{v:.2f} s", f"{ref:.2f} s"))
        else:
            rows.append((key, "-" if v is None else f"{100 * v:.1f} %", f"{100 * ref:.1f} %"))
    return rows

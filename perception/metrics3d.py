"""3D keypoint metrics: PCK (paper eq. 8) and OKS (paper eq. 9) on metric errors in millimetres.

A keypoint error is the Euclidean distance between the estimated and the true 3D keypoint.
A missed keypoint (no estimate, or no valid depth) has error NaN: PCK counts it as a failure and
OKS lets it contribute 0, so a method cannot gain by abstaining. Choices of the object scale s and
the per-keypoint constants k are justified in docs/metrics.md.
"""

from __future__ import annotations

import numpy as np

from perception.errors import ConfigError
from perception.keypoints import KEYPOINT_NAMES, PICK_INDEX

BUD_TIP_INDEX = KEYPOINT_NAMES.index("bud_tip")

# Per-keypoint OKS constants k_i (COCO's 2*sigma_i), in KEYPOINT_NAMES order: lenient on the
# ambiguous tips, stricter on the nodes and strictest on the pick point (docs/metrics.md).
OKS_K: dict[str, float] = {
    "bud_tip": 0.08, "leaf1_tip": 0.08, "leaf1_node": 0.065, "leaf2_tip": 0.08,
    "leaf2_node": 0.065, "leaf3_tip": 0.08, "leaf3_node": 0.065, "pick_point": 0.055,
}
DEFAULT_OKS_K: np.ndarray = np.array([OKS_K[name] for name in KEYPOINT_NAMES])
DEFAULT_PCK_THRESHOLDS_MM: tuple[float, ...] = (5.0, 10.0, 20.0)


class MetricsError(ConfigError):
    """A metric argument (errors, thresholds, scale, k or mask) holds a bad value."""


def _errors(errors_mm: object) -> np.ndarray:
    """Return errors as float (None -> NaN), raising MetricsError on negative or infinite entries."""
    e = np.asarray(errors_mm, dtype=float)
    bad = np.isinf(e) | (e < 0)
    if bad.any():
        raise MetricsError("errors_mm", float(e[bad].flat[0]), "errors must be >= 0 mm (NaN/None = missed)")
    return e


def keypoint_errors_mm(estimate_mm: np.ndarray, truth_mm: np.ndarray) -> np.ndarray:
    """Euclidean 3D errors (...) of keypoints (..., 3); NaN where the estimate has a NaN coordinate."""
    est, gt = np.asarray(estimate_mm, dtype=float), np.asarray(truth_mm, dtype=float)
    if est.shape[-1:] != (3,) or gt.shape[-1:] != (3,):
        raise MetricsError("estimate_mm", f"shapes {est.shape}, {gt.shape}", "keypoints need shape (..., 3)")
    return np.linalg.norm(est - gt, axis=-1)


def shoot_scale_mm(keypoints_mm: np.ndarray) -> np.ndarray:
    """Object scale s of shoots (..., 8, 3): the 3D bud_tip - pick_point distance in mm."""
    k = np.asarray(keypoints_mm, dtype=float)
    if k.shape[-2:] != (len(KEYPOINT_NAMES), 3):
        raise MetricsError("keypoints_mm", f"shape {k.shape}", f"needs shape (..., {len(KEYPOINT_NAMES)}, 3)")
    return np.linalg.norm(k[..., BUD_TIP_INDEX, :] - k[..., PICK_INDEX, :], axis=-1)


def pck(errors_mm: object, thresholds_mm: object = DEFAULT_PCK_THRESHOLDS_MM) -> np.ndarray:
    """Eq. 8: share of all keypoints with a finite error <= T, for each threshold T (shape of thresholds_mm)."""
    e = _errors(errors_mm).ravel()
    if e.size == 0:
        raise MetricsError("errors_mm", "empty", "PCK needs at least one keypoint")
    t = np.asarray(thresholds_mm, dtype=float)
    if not (np.isfinite(t) & (t >= 0)).all():
        raise MetricsError("thresholds_mm", thresholds_mm, "thresholds must be finite and >= 0 mm")
    hit = np.isfinite(e)[:, None] & (e[:, None] <= t.ravel()[None, :])  # NaN <= t is False: a miss is a failure
    return hit.mean(axis=0).reshape(t.shape)


def oks(errors_mm: object, scale_mm: object, k: object = DEFAULT_OKS_K,
        has_truth: np.ndarray | None = None) -> np.ndarray:
    """Eq. 9: mean over keypoints with ground truth of exp(-d^2 / (2 s^2 k^2)) for errors (..., K) -> (...)."""
    e = _errors(errors_mm)
    if e.ndim < 1:
        raise MetricsError("errors_mm", f"shape {e.shape}", "needs shape (..., K)")
    s = np.asarray(scale_mm, dtype=float)
    if not (np.isfinite(s) & (s > 0)).all():
        raise MetricsError("scale_mm", scale_mm, "object scale must be finite and > 0 mm")
    kk = np.asarray(k, dtype=float)
    if kk.ndim > 1 or (kk.ndim == 1 and kk.shape[0] != e.shape[-1]) or not (np.isfinite(kk) & (kk > 0)).all():
        raise MetricsError("k", k, f"needs a positive scalar or {e.shape[-1]} positive values")
    gt = np.ones(e.shape, dtype=bool) if has_truth is None else np.broadcast_to(np.asarray(has_truth, bool), e.shape)
    score = np.where(np.isfinite(e), np.exp(-np.nan_to_num(e) ** 2 / (2.0 * s[..., None] ** 2 * kk ** 2)), 0.0)
    n = gt.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.where(gt, score, 0.0).sum(axis=-1) / np.maximum(n, 1), np.nan)

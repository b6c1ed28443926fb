"""Multi-frame depth fusion of one keypoint's N depth samples (the paper's adaptive rule and baselines).

Every function works on arrays of shape (..., N): the last axis holds the N depth samples of one
keypoint over a window of frames (oldest first), the leading axes are any batch of keypoints.
A sample of 0 or NaN is invalid (the z16 convention: 0 = no depth).

Rules (see docs/fusion.md):

* ``single``  - the last frame's sample (NaN if it is invalid), the no-fusion baseline.
* ``mean``    - mean of the valid samples.
* ``median``  - median of the valid samples.
* ``adaptive`` - the paper's rule: sigma <= T -> mean of the valid samples, else their median.
* ``adaptive-scaled`` - as ``adaptive`` with T(z) = max(T, k * RMS(z)), RMS(z) = z^2 s / (f B),
  z = median of the valid samples, so that the test keeps acting as an outlier detector at range.
* ``rs-temporal`` - the RealSense SDK temporal filter; it runs on whole z16 frames and lives in
  :mod:`perception.rs_temporal`, so :func:`fuse_depth` refuses it.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np

from perception import d435
from perception.errors import ConfigError

RULES: tuple[str, ...] = ("single", "mean", "median", "adaptive", "adaptive-scaled", "rs-temporal")
ARRAY_RULES: tuple[str, ...] = RULES[:-1]  # the rules fuse_depth handles; rs-temporal needs frames
RS_TEMPORAL_RULE = "rs-temporal"

# D435 stereo defaults at 640x480 (perception.d435; shared depth-camera notes, section 3.1).
DEFAULT_SUBPIXEL_PX = d435.SUBPIXEL_PX
DEFAULT_BASELINE_M = d435.BASELINE_M
DEFAULT_FOCAL_PX = d435.DEPTH_FOCAL_PX


class FusionError(ConfigError):
    """A fusion argument (rule, threshold or samples) holds a bad value."""


class Estimator(IntEnum):
    """Which estimator produced a fused value; stored as int8 codes in ``FusionResult.rule_used``."""

    NONE = 0  # no valid sample: d_hat is NaN
    SINGLE = 1
    MEAN = 2
    MEDIAN = 3


ESTIMATOR_NAMES: tuple[str, ...] = tuple(e.name.lower() for e in Estimator)


class FusionResult(NamedTuple):
    """Fused depth per keypoint with the estimator used, valid-sample count and spread (shapes (...))."""

    d_hat: np.ndarray  # metres, NaN where no valid sample (or, for "single", the last one is invalid)
    rule_used: np.ndarray  # int8 Estimator codes; ESTIMATOR_NAMES[code] is the name
    n_valid: np.ndarray  # number of valid samples in the window
    sigma: np.ndarray  # population std (ddof=0) of the valid samples, metres; NaN if n_valid == 0, 0 if 1

    def rule_names(self) -> np.ndarray:
        """Return ``rule_used`` as an array of estimator names ('none', 'single', 'mean', 'median')."""
        return np.asarray(ESTIMATOR_NAMES, dtype=object)[self.rule_used]


def valid_mask(samples_m: np.ndarray) -> np.ndarray:
    """Return True where a depth sample is valid (finite and non-zero)."""
    return np.isfinite(samples_m) & (samples_m != 0)


def mean_of_valid(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Mean over the last axis of the entries where ``valid``; NaN where none is valid."""
    n = valid.sum(axis=-1)
    total = np.where(valid, x, 0.0).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def std_of_valid(x: np.ndarray, valid: np.ndarray, mu: np.ndarray | None = None) -> np.ndarray:
    """Population std (ddof=0) over the last axis of the valid entries (``mu`` = their mean if known); NaN if none."""
    mu = mean_of_valid(x, valid) if mu is None else mu
    dev2 = np.where(valid, x - mu[..., None], 0.0) ** 2
    n = valid.sum(axis=-1)
    return np.where(n > 0, np.sqrt(dev2.sum(axis=-1) / np.maximum(n, 1)), np.nan)


def median_of_valid(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Median over the last axis of the valid entries (mean of the two middle ones if even); NaN if none."""
    if x.shape[-1] == 0:
        return np.full(x.shape[:-1], np.nan)
    ordered = np.sort(np.where(valid, x, np.inf), axis=-1)  # invalid entries sort last
    n = valid.sum(axis=-1)
    lo = np.maximum((n - 1) // 2, 0)[..., None]
    hi = np.maximum(n // 2, 0)[..., None]
    mid = 0.5 * (np.take_along_axis(ordered, lo, -1) + np.take_along_axis(ordered, hi, -1))[..., 0]
    return np.where(n > 0, mid, np.nan)


def rms_z_m(z_m: np.ndarray, focal_px: float = DEFAULT_FOCAL_PX, baseline_m: float = DEFAULT_BASELINE_M,
            subpixel_px: float = DEFAULT_SUBPIXEL_PX) -> np.ndarray:
    """Intel's stereo depth RMS noise RMS(z) = z^2 * s / (f * B), in metres."""
    z_m = np.asarray(z_m, dtype=float)
    return z_m * z_m * subpixel_px / (focal_px * baseline_m)


def scaled_threshold_m(z_m: np.ndarray, threshold_m: float, k: float = 3.0, focal_px: float = DEFAULT_FOCAL_PX,
                       baseline_m: float = DEFAULT_BASELINE_M,
                       subpixel_px: float = DEFAULT_SUBPIXEL_PX) -> np.ndarray:
    """Depth-scaled threshold T(z) = max(T, k * RMS(z)); NaN z gives T."""
    t = k * rms_z_m(z_m, focal_px, baseline_m, subpixel_px)
    return np.where(np.isfinite(t), np.maximum(threshold_m, t), threshold_m)


def _check_positive(field: str, value: float, *, allow_zero: bool = False) -> None:
    """Raise FusionError unless ``value`` is a finite number > 0 (>= 0 with ``allow_zero``)."""
    ok = isinstance(value, (int, float, np.floating, np.integer)) and np.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        raise FusionError(field, value, "must be a finite number " + (">= 0" if allow_zero else "> 0"))


def _check_samples(samples_m: np.ndarray) -> np.ndarray:
    """Return ``samples_m`` as a float array of shape (..., N), N >= 1, with no negative or infinite value."""
    x = np.asarray(samples_m, dtype=float)
    if x.ndim < 1 or x.shape[-1] < 1:
        raise FusionError("samples_m", f"shape {x.shape}", "needs shape (..., N) with N >= 1 samples")
    bad = np.isinf(x) | (x < 0)
    if bad.any():
        first = x[bad].flat[0]
        raise FusionError("samples_m", float(first), "depth samples must be >= 0 m (0 or NaN = invalid)")
    return x


def fuse_depth(samples_m: np.ndarray, threshold_m: float = 0.01, rule: str = "adaptive", *, k: float = 3.0,
               focal_px: float = DEFAULT_FOCAL_PX, baseline_m: float = DEFAULT_BASELINE_M,
               subpixel_px: float = DEFAULT_SUBPIXEL_PX) -> FusionResult:
    """Fuse N depth samples per keypoint (shape (..., N), 0/NaN invalid) into one depth d_hat by ``rule``."""
    if rule == RS_TEMPORAL_RULE:
        raise FusionError("rule", rule, "runs on whole z16 frames: use perception.rs_temporal.rs_temporal_sample")
    if rule not in ARRAY_RULES:
        raise FusionError("rule", rule, f"unknown fusion rule; choose one of {RULES}")
    _check_positive("threshold_m", threshold_m, allow_zero=True)
    if rule == "adaptive-scaled":
        for field, value in (("k", k), ("focal_px", focal_px), ("baseline_m", baseline_m),
                             ("subpixel_px", subpixel_px)):
            _check_positive(field, value)
    x = _check_samples(samples_m)
    valid = valid_mask(x)
    n_valid = valid.sum(axis=-1)
    mean = mean_of_valid(x, valid)
    sigma = std_of_valid(x, valid, mean)
    has = n_valid > 0
    code = np.full(n_valid.shape, Estimator.NONE, dtype=np.int8)
    if rule == "single":
        last_ok = valid[..., -1]
        d_hat = np.where(last_ok, x[..., -1], np.nan)
        code[last_ok] = Estimator.SINGLE
    elif rule == "mean":
        d_hat = mean
        code[has] = Estimator.MEAN
    elif rule == "median":
        d_hat = median_of_valid(x, valid)
        code[has] = Estimator.MEDIAN
    else:
        median = median_of_valid(x, valid)
        t = threshold_m if rule == "adaptive" else scaled_threshold_m(
            median, threshold_m, k, focal_px, baseline_m, subpixel_px)
        use_mean = has & (sigma <= t)
        d_hat = np.where(use_mean, mean, median)
        code[has] = Estimator.MEDIAN
        code[use_mean] = Estimator.MEAN
    return FusionResult(d_hat=np.asarray(d_hat, dtype=float), rule_used=code, n_valid=n_valid, sigma=sigma)

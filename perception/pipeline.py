"""The one picking-point localization pipeline: per-frame keypoints -> depth -> 3-D -> fused world points.

Every caller (the harvest episode, ``teasim sweep``, a real camera) hands this module the same
things: per-frame keypoint pixels of S shoots (S, K, N, 2) (from :func:`perception.tracking.follow`
or a tracker), the N aligned z16 depth frames, the N camera poses and timestamps, and a
:class:`CameraModel` read from the camera (intrinsics, depth scale, the depth imager's focal length
and stereo baseline). :func:`fuse_window` returns world keypoints (S, K, 3) at the last frame.
Nothing here imports the simulator; ground truth is never an input. :class:`TargetLocalizer` follows one target
through a window whose camera may move (a servoed approach): with ``ego_motion`` each frame's pixels are carried
into the next by the two poses (:func:`camera_motion_px`, the target's depth) before detections are matched.

Depth per keypoint and frame (``depth_sampling``):

* ``median``: the median of the valid depths in a ``sample_window_px`` window (1 = the paper's
  single pixel);
* ``nearest-cluster``: the valid depths of the window are split into surfaces at gaps larger than
  ``cluster_gap_m``; the nearest surface with at least ``cluster_min_px`` pixels gives its median.
  A 3 mm stem in front of a background 0.5 m behind never fuses with it.

Rules (``rule``):

* the array rules of :mod:`perception.fusion` (``adaptive`` is the paper's): the depth samples of
  the frames that pass the 2-D consistency check are fused into one depth, deprojected at the last
  frame's pixel;
* ``kalman``: every frame is deprojected on its own (the stem radius added along the view ray for
  stem keypoints: the camera sees the surface, the pick point is on the axis); per keypoint the
  nearest consistent cluster of depths over the window is kept, the stem-length plausibility check
  drops frames whose stem segment is too short or too long, and a constant-velocity Kalman filter
  (velocity damped with time constant ``velocity_time_constant_s``) with a Mahalanobis gate and a
  speed bound fuses the N 3-D measurements into the position (and velocity) at the last frame.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from perception import d435
from perception.checks import (
    Check,
    Checked,
    Flag,
    Maybe,
    Number,
    OneOf,
    Seq,
    integer,
    non_negative,
    pair,
    positive,
    spec,
)
from perception.deproject import Intrinsics, deproject, project, reproject
from perception.detector import NUM_KEYPOINTS, Detection, Detector
from perception.errors import ConfigError
from perception.fusion import (
    ESTIMATOR_NAMES,
    RS_TEMPORAL_RULE,
    RULES,
    FusionError,
    fuse_depth,
    median_of_valid,
    rms_z_m,
)
from perception.rs_temporal import RsTemporalConfig
from perception.tracking import TrackerConfig, TrackResult, follow, track

KALMAN_RULE = "kalman"
PIPELINE_RULES: tuple[str, ...] = RULES + (KALMAN_RULE,)
KEYPOINT_SOURCES: tuple[str, ...] = ("redetect", "track")
DEPTH_SAMPLINGS: tuple[str, ...] = ("nearest-cluster", "median")
# Keypoint indices of the shoot's stem axis (leaf1_node, leaf2_node, leaf3_node, pick_point; sim/keypoints.py)
# and the stem segments checked for length: perception takes them as settings, not from the simulator.
DEFAULT_STEM_KEYPOINTS: tuple[int, ...] = (2, 4, 6, 7)
DEFAULT_STEM_PAIRS: tuple[tuple[int, int], ...] = ((6, 7), (4, 6))
CHI2_3DOF_P999 = 16.27  # 99.9 % quantile of chi-square with 3 degrees of freedom


class LocalizeError(FusionError):
    """A localization setting, window or detector choice holds a bad value."""


class Status(enum.IntEnum):
    """Why a keypoint has (or has no) fused estimate; stored as int8 codes."""

    OK = 0
    NOT_REPORTED = 1  # the detector never gave this keypoint in the window
    TRACK_LOST = 2  # reported once, but no pixel where the rule needs one (the last frame for the array rules)
    NO_DEPTH = 3  # pixels, but no valid depth at any of them
    INCONSISTENT = 4  # depths, but every frame failed the consistency / plausibility checks


STATUS_NAMES: tuple[str, ...] = ("ok", "keypoint not reported", "track lost", "no valid depth", "depth inconsistent")


FRAMES = integer(1, 100_000)  # N, a window length in frames
RULE = OneOf(PIPELINE_RULES)
THRESHOLD = non_negative("m")  # T of the adaptive rules
DEPTH_RANGE = pair(0.0, None, "m")


def _declared(check: Check, name: str, value: Any) -> Any:
    """`check` on `value`, a failure a LocalizeError naming `name`."""
    try:
        return check.check(name, value)
    except ConfigError as exc:
        raise LocalizeError(name, value, exc.reason) from None


def check_frames(name: str, value: Any) -> int:
    """Raise LocalizeError unless ``value`` is an integer window length >= 1."""
    return int(_declared(FRAMES, name, value))


def check_rule(name: str, value: Any) -> str:
    """Raise LocalizeError unless ``value`` is one of PIPELINE_RULES."""
    return _declared(RULE, name, value)


def check_threshold(name: str, value: Any) -> float:
    """Raise LocalizeError unless ``value`` is a finite threshold >= 0 m."""
    return float(_declared(THRESHOLD, name, value))


def check_depth_range(name: str, value: Any) -> tuple[float, float]:
    """Raise LocalizeError unless ``value`` is a (low, high) pair of depths with 0 <= low <= high."""
    lo, hi = _declared(DEPTH_RANGE, name, tuple(value) if isinstance(value, list) else value)
    return float(lo), float(hi)


@dataclass(frozen=True)
class CameraModel:
    """What localization needs of the camera: colour intrinsics, depth scale and the stereo noise parameters."""

    intrinsics: Intrinsics
    depth_scale_m: float = d435.DEPTH_UNITS_M
    depth_focal_px: float = d435.DEPTH_FOCAL_PX  # the depth imager's focal length (noise model, rs-temporal delta)
    baseline_m: float = d435.BASELINE_M
    subpixel_px: float = d435.SUBPIXEL_PX
    fps: float = float(d435.FPS)

    @classmethod
    def from_json(cls, camera: Mapping[str, Any]) -> CameraModel:
        """Build from a parsed camera.json (docs/recording-format.md); stereo fields fall back to D435 defaults."""
        defaults = cls.__dataclass_fields__
        get = lambda key, name: float(camera.get(key, defaults[name].default))  # noqa: E731
        return cls(Intrinsics.from_json(camera), get("depth_scale", "depth_scale_m"),
                   get("depth_focal_px", "depth_focal_px"), get("baseline_m", "baseline_m"),
                   get("subpixel_px", "subpixel_px"), get("fps", "fps"))

    def rs_temporal_config(self, base: RsTemporalConfig = RsTemporalConfig()) -> RsTemporalConfig:
        """The SDK filter settings of ``base`` with this camera's depth units, baseline, rate and depth focal."""
        return dataclasses.replace(base, depth_units_m=self.depth_scale_m, baseline_mm=self.baseline_m * 1000.0,
                                   fps=max(1, int(round(self.fps))), disparity_focal_px=self.depth_focal_px)


@dataclass(frozen=True)
class LocalizeConfig(Checked):
    """One localization setting, shared by the episode and the sweep (lengths in m, pixels in px, times in s)."""

    ERROR = LocalizeError
    frames: int = spec(10, FRAMES, "N, window length in frames")
    rule: str = spec(KALMAN_RULE, RULE, "fusion rule; adaptive is the paper's")
    threshold_m: float = spec(0.01, THRESHOLD, "T of the adaptive rules (ignored by the others)")
    keypoints: str = spec("redetect", OneOf(KEYPOINT_SOURCES),
                          "redetect: detect in every frame, LK bridges gaps; track: detect once, LK chain")
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    depth_sampling: str = spec("nearest-cluster", OneOf(DEPTH_SAMPLINGS),
                               "nearest-cluster, or median (of the window; 1x1 = the paper's single pixel)")
    sample_window_px: int = spec(5, Number(1, 99, integer=True, unit="px"),
                                 "odd side of the depth window around each keypoint pixel")
    cluster_gap_m: float = spec(0.01, positive("m"), "depths farther apart than this belong to different surfaces")
    cluster_min_px: int = spec(2, integer(1), "a surface needs this many pixels of the window (1 for a 1x1 window)")
    temporal_cluster_share: float = spec(0.25, Number(0.0, 1.0, lo_open=True),
                                         "kalman: the nearest depth cluster over frames needs this share of N")
    stem_radius_m: float = spec(0.0015, non_negative("m"), "added along the view ray for stem keypoints (0 = none)")
    stem_keypoints: tuple[int, ...] = spec(DEFAULT_STEM_KEYPOINTS, Seq(integer(0, 7)), "keypoints on the stem axis")
    stem_pairs: tuple[tuple[int, int], ...] = spec(DEFAULT_STEM_PAIRS, Seq(Seq(integer(0, 7), 2)),
                                                   "stem segments whose length the kalman rule checks")
    stem_length_tolerance: float = spec(0.5, positive(), "kalman: a segment off its window median by more than this "
                                                         "share is dropped")
    stem_length_floor_m: float = spec(0.003, non_negative("m"), "... but never by less than this")
    max_speed_m_s: float = spec(1.5, positive("m/s"), "kalman: measurements implying a faster keypoint are dropped")
    accel_noise_m_s2: float = spec(20.0, positive("m/s^2"), "kalman: white-noise acceleration std of the motion model")
    velocity_time_constant_s: float = spec(0.15, positive("s"), "kalman: velocity decays with this time constant")
    pixel_noise_px: float = spec(1.0, non_negative("px"), "kalman: lateral measurement noise of a keypoint pixel")
    depth_noise_floor_m: float = spec(0.001, non_negative("m"), "kalman: added to the stereo RMS(z) of the camera")
    gate_chi2: float = spec(CHI2_3DOF_P999, positive(), "kalman: Mahalanobis gate on the innovation")
    associate_gate_px: float = spec(40.0, positive("px"), "farthest pick-keypoint distance of a target from its "
                                                          "predicted pixel")
    # since session 22: a servoed approach moves the image 10-22 px a frame, past the tracker's 20 px association
    ego_motion: bool = spec(True, Flag(), "redetect: a keypoint's pixel in the previous frame is carried by the "
                                          "camera's own move (the frames' poses, at the target's depth) before "
                                          "detections are matched to it and LK searches from it")
    scaled_k: float = spec(3.0, positive(), "k of adaptive-scaled: T(z) = max(T, k * RMS(z))")
    rs_temporal: RsTemporalConfig = field(default_factory=RsTemporalConfig)  # alpha, delta, persistence
    depth_range_m: tuple[float, float] | None = spec(None, Maybe(DEPTH_RANGE),
                                                     "scoring only: keypoints at this true depth (None = all)")

    def check(self) -> None:
        if not isinstance(self.stem_keypoints, tuple) or not isinstance(self.stem_pairs, tuple):
            raise LocalizeError("stem_keypoints", self.stem_keypoints, "stem keypoints and pairs must be tuples")
        if self.sample_window_px % 2 == 0:
            raise LocalizeError("sample_window_px", self.sample_window_px, "must be an odd positive integer")
        if self.depth_range_m is not None:
            object.__setattr__(self, "depth_range_m", check_depth_range("depth_range_m", self.depth_range_m))


# ------------------------------------------------------------------ depth per frame
def window_depths(depth_z16: np.ndarray, uv_px: np.ndarray, depth_scale_m: float, window_px: int) -> np.ndarray:
    """Depths (..., N, window^2) in metres around pixels (..., N, 2) of frames (N, H, W); NaN = invalid/outside."""
    depth = np.asarray(depth_z16)
    uv = np.asarray(uv_px, float)
    n, h, w = depth.shape
    if uv.shape[-1] != 2 or uv.shape[-2] != n:
        raise LocalizeError("uv_px", f"shape {uv.shape}", f"needs shape (..., {n}, 2) for {n} frames")
    centre = np.floor(uv + 0.5)
    half = window_px // 2
    dv, du = np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1), indexing="ij")
    cols = centre[..., 0, None] + du.ravel()
    rows = centre[..., 1, None] + dv.ravel()
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)  # NaN compares False
    frame = np.broadcast_to(np.arange(n)[:, None], cols.shape)
    raw = depth[frame, np.where(inside, rows, 0).astype(np.intp), np.where(inside, cols, 0).astype(np.intp)]
    return np.where(inside & (raw > 0), raw * depth_scale_m, np.nan)


def nearest_cluster(values: np.ndarray, gap: float, min_count: int | np.ndarray) -> np.ndarray:
    """Mask (..., M) of the values in the nearest cluster with >= min_count members (gaps > ``gap`` split).

    Values (..., M) are sorted per row and split where consecutive values differ by more than ``gap``;
    the smallest-valued cluster with at least ``min_count`` members (one count, or one per row: shape
    (...)) is kept. NaN values are never members; a row with no cluster that large gets an all-False mask.
    """
    x = np.asarray(values, float)
    order = np.argsort(np.where(np.isfinite(x), x, np.inf), axis=-1)
    s = np.take_along_axis(x, order, -1)
    ok = np.isfinite(s)
    jump = np.concatenate([np.zeros(s.shape[:-1] + (1,), bool), np.diff(s, axis=-1) > gap], axis=-1)
    label = np.cumsum(jump, axis=-1)
    label = np.where(ok, label, -1)
    same = (label[..., :, None] == label[..., None, :]) & ok[..., None, :]
    count = same.sum(axis=-1)
    eligible = ok & (count >= np.asarray(min_count)[..., None])
    first = np.where(eligible, label, np.iinfo(np.int64).max).min(axis=-1, keepdims=True)
    member_sorted = eligible & (label == first)
    mask = np.zeros_like(member_sorted)
    np.put_along_axis(mask, order, member_sorted, -1)
    return mask


def sample_frames(depth_z16: np.ndarray, uv_px: np.ndarray, camera: CameraModel, config: LocalizeConfig) -> np.ndarray:
    """Depth (..., N) in metres per keypoint and frame by ``config.depth_sampling``; NaN = no depth."""
    z = window_depths(depth_z16, uv_px, camera.depth_scale_m, config.sample_window_px)
    valid = np.isfinite(z)
    if config.depth_sampling == "nearest-cluster":
        valid = nearest_cluster(z, config.cluster_gap_m, min(config.cluster_min_px, z.shape[-1]))
    return median_of_valid(np.where(valid, z, 0.0), valid)


def temporal_cluster_count(n_measured: np.ndarray, n_frames: int, config: LocalizeConfig) -> np.ndarray:
    """Members (...) the kalman rule's nearest depth cluster over the window needs, per keypoint measured in
    ``n_measured`` (...) of ``n_frames`` frames: ``temporal_cluster_share`` of N, so that a near surface seen
    in a frame or two (a leaf passing in front) does not win over the stem seen in the others; but at most
    all the measured frames (at least 1), so that a keypoint measured in fewer frames than that (it left the
    image, or was occluded, for the rest of the window) keeps its measurements when they agree, instead of
    losing every frame as 'depth inconsistent'."""
    share = max(1, int(np.ceil(config.temporal_cluster_share * n_frames)))
    return np.clip(np.asarray(n_measured), 1, share)


# ------------------------------------------------------------------ 3-D per frame
def stem_radius_per_keypoint(n_keypoints: int, config: LocalizeConfig) -> np.ndarray:
    """(K,) radius added along the view ray: the stem radius for stem keypoints, 0 elsewhere."""
    r = np.zeros(n_keypoints)
    idx = [k for k in config.stem_keypoints if 0 <= k < n_keypoints]
    r[idx] = config.stem_radius_m
    return r


def deproject_to_axis(intrinsics: Intrinsics, uv_px: np.ndarray, depth_m: np.ndarray,
                      radius_m: np.ndarray) -> np.ndarray:
    """Camera-frame points (..., 3) of surface pixels moved ``radius_m`` (broadcast) further along their view ray."""
    p = deproject(intrinsics, uv_px, depth_m)
    norm = np.linalg.norm(p, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return p + np.asarray(radius_m, float)[..., None] * p / norm


def stem_length_plausible(points: np.ndarray, pairs: tuple[tuple[int, int], ...], tolerance: float,
                          floor_m: float) -> np.ndarray:
    """Mask (S, K, N) of frames whose stem segments (pairs of keypoints) keep a plausible length.

    A rigid stem keeps its segment lengths while it sways. Per pair and frame, a length off the
    window's median length by more than max(tolerance * median, floor_m) marks the keypoint of the
    pair that lies farther from its own window median position as implausible in that frame.
    """
    pts = np.asarray(points, float)
    ok = np.ones(pts.shape[:-1], bool)
    finite = np.isfinite(pts).all(axis=-1)
    centre = np.stack([median_of_valid(np.where(finite, pts[..., i], 0.0), finite) for i in range(3)], axis=-1)
    off = np.linalg.norm(pts - centre[..., None, :], axis=-1)  # (S, K, N)
    for a, b in pairs:
        if max(a, b) >= pts.shape[1]:
            continue
        length = np.linalg.norm(pts[:, a] - pts[:, b], axis=-1)  # (S, N)
        has = np.isfinite(length)
        med = median_of_valid(np.where(has, length, 0.0), has)
        bad = has & (np.abs(length - med[:, None]) > np.maximum(tolerance * med, floor_m)[:, None])
        blame_a = np.nan_to_num(off[:, a], nan=np.inf) >= np.nan_to_num(off[:, b], nan=np.inf)
        ok[:, a] &= ~(bad & blame_a)
        ok[:, b] &= ~(bad & ~blame_a)
    return ok


class KalmanResult(NamedTuple):
    """Fused state at the last frame per keypoint (...): position, velocity, frames used, position std."""

    position: np.ndarray  # (..., 3) NaN where no measurement was accepted
    velocity: np.ndarray  # (..., 3)
    n_used: np.ndarray  # (...) measurements accepted
    sigma_m: np.ndarray  # (...) sqrt(trace(P_pos) / 3)


def measurement_covariance(points_cam: np.ndarray, R_world_camera: np.ndarray, camera: CameraModel,
                           config: LocalizeConfig) -> np.ndarray:
    """(..., N, 3, 3) world-frame covariance of camera points (..., N, 3) seen by cameras R (N, 3, 3)."""
    z = np.abs(points_cam[..., 2])
    lateral = z * config.pixel_noise_px / camera.intrinsics.fx
    depth = np.sqrt(rms_z_m(z, camera.depth_focal_px, camera.baseline_m, camera.subpixel_px) ** 2
                    + config.depth_noise_floor_m ** 2 + camera.depth_scale_m ** 2 / 12.0)
    var = np.stack([lateral ** 2 + 1e-12, lateral ** 2 + 1e-12, depth ** 2], axis=-1)  # (..., N, 3)
    cov_cam = var[..., :, None] * np.eye(3)
    return np.einsum("nij,...njk,nlk->...nil", R_world_camera, cov_cam, R_world_camera)


def kalman_fuse(points: np.ndarray, accept: np.ndarray, times_s: np.ndarray, cov: np.ndarray,
                config: LocalizeConfig) -> KalmanResult:
    """Constant-velocity (damped) Kalman filter over N 3-D measurements (..., N, 3) -> state at times_s[-1].

    The filter starts at the first accepted measurement with zero velocity (velocity std
    max_speed / 2); each later accepted measurement is gated by the Mahalanobis distance of its
    innovation (``gate_chi2``) and by the speed it implies from the last accepted one
    (``max_speed_m_s`` plus 3 measurement stds); what passes updates the filter.
    """
    x = np.asarray(points, float)
    lead, n = x.shape[:-2], x.shape[-2]
    acc = np.asarray(accept, bool) & np.isfinite(x).all(axis=-1)
    t = np.asarray(times_s, float)
    pos = np.full(lead + (3,), np.nan)
    vel = np.zeros(lead + (3,))
    P = np.zeros(lead + (6, 6))
    started = np.zeros(lead, bool)
    used = np.zeros(lead, int)
    t_state = np.full(lead, np.nan)
    last_meas = np.full(lead + (3,), np.nan)
    t_meas = np.full(lead, np.nan)
    eye = np.eye(3)
    tau, q = config.velocity_time_constant_s, config.accel_noise_m_s2 ** 2
    for k in range(n):
        z, Rk, a = x[..., k, :], cov[..., k, :, :], acc[..., k]
        # predict the started states to t[k]
        dt = np.where(started, t[k] - t_state, 0.0)
        decay = np.exp(-dt / tau)
        gain = tau * (1.0 - decay)  # integral of the decaying velocity over dt
        F = np.zeros(lead + (6, 6))
        F[..., :3, :3] = eye
        F[..., :3, 3:] = gain[..., None, None] * eye
        F[..., 3:, 3:] = decay[..., None, None] * eye
        G = np.concatenate([np.broadcast_to(0.5 * dt[..., None, None] ** 2 * eye, lead + (3, 3)),
                            np.broadcast_to(dt[..., None, None] * eye, lead + (3, 3))], axis=-2)
        Q = q * G @ np.swapaxes(G, -1, -2)
        state = np.concatenate([np.nan_to_num(pos), vel], axis=-1)
        state_p = np.einsum("...ij,...j->...i", F, state)
        P_p = F @ P @ np.swapaxes(F, -1, -2) + Q
        # gate and update
        innov = z - state_p[..., :3]
        S = P_p[..., :3, :3] + Rk
        S_inv = np.linalg.inv(np.where(started[..., None, None], S, eye))
        d2 = np.einsum("...i,...ij,...j->...", np.nan_to_num(innov), S_inv, np.nan_to_num(innov))
        gap = np.where(np.isfinite(t_meas), t[k] - t_meas, np.inf)
        jump = np.linalg.norm(z - last_meas, axis=-1)
        slack = 3.0 * np.sqrt(np.trace(Rk, axis1=-2, axis2=-1))
        fast = np.isfinite(jump) & (jump > config.max_speed_m_s * gap + slack)
        update = started & a & (d2 <= config.gate_chi2) & ~fast
        K = P_p[..., :, :3] @ S_inv  # (..., 6, 3)
        new_state = state_p + np.einsum("...ij,...j->...i", K, np.nan_to_num(innov))
        new_P = P_p - K @ P_p[..., :3, :]
        start = ~started & a
        P0 = np.zeros(lead + (6, 6))
        P0[..., :3, :3] = Rk
        P0[..., 3:, 3:] = (config.max_speed_m_s / 2.0) ** 2 * eye
        prop = started & ~update
        pos = np.where(update[..., None], new_state[..., :3], np.where(prop[..., None], state_p[..., :3],
                                                                       np.where(start[..., None], z, pos)))
        vel = np.where(update[..., None], new_state[..., 3:], np.where(prop[..., None], state_p[..., 3:], vel))
        P = np.where(update[..., None, None], new_P, np.where(prop[..., None, None], P_p,
                                                              np.where(start[..., None, None], P0, P)))
        took = update | start
        last_meas = np.where(took[..., None], z, last_meas)
        t_meas = np.where(took, t[k], t_meas)
        used += took
        t_state = np.where(started | start, t[k], t_state)
        started |= start
    sigma = np.sqrt(np.trace(P[..., :3, :3], axis1=-2, axis2=-1) / 3.0)
    return KalmanResult(np.where(started[..., None], pos, np.nan), np.where(started[..., None], vel, np.nan),
                        used, np.where(started, sigma, np.nan))


def predict_position(position: np.ndarray, velocity: np.ndarray, horizon_s: float | np.ndarray,
                     config: LocalizeConfig) -> np.ndarray:
    """The damped motion model's position ``horizon_s`` after the fused state (the velocity decays with tau)."""
    tau = config.velocity_time_constant_s
    h = np.asarray(horizon_s, float)
    return np.asarray(position, float) + (tau * (1.0 - np.exp(-h / tau)))[..., None] * np.nan_to_num(velocity)


def predict_reverting(position: np.ndarray, mean: np.ndarray, horizon_s: float | np.ndarray,
                      time_constant_s: float) -> np.ndarray:
    """A swaying point ``horizon_s`` after it was last fused at ``position``, by a mean-reverting model:
    mean + (position - mean) exp(-horizon / time_constant), with ``mean`` its position averaged over the
    observed window (the sway's equilibrium estimate). Twig modes of a few Hz decorrelate the point within
    ~0.1 s, so over a longer horizon the best guess is the mean, not the last position or an extrapolation
    (docs/harvest.md, "Sway-aware cut"). A time constant of 0 gives the mean for any horizon > 0."""
    h = np.asarray(horizon_s, float)
    if time_constant_s < 0:
        raise LocalizeError("time_constant_s", time_constant_s, "must be >= 0 seconds")
    w = np.where(h <= 0, 1.0, np.exp(-h / time_constant_s) if time_constant_s > 0 else 0.0)
    p, m = np.asarray(position, float), np.asarray(mean, float)
    return m + np.asarray(w)[..., None] * (p - m)


# ------------------------------------------------------------------ one window
@dataclass(frozen=True, eq=False)
class FusedKeypoints:
    """Fused keypoints of S shoots at the window's last frame (K keypoints), with the bookkeeping."""

    world: np.ndarray  # (S, K, 3) m, NaN where unknown
    velocity: np.ndarray  # (S, K, 3) m/s (kalman; 0 for the array rules), NaN where unknown
    window_mean: np.ndarray  # (S, K, 3) m: the mean of the accepted per-frame points (kalman; else = world)
    depth_m: np.ndarray  # (S, K) planar depth of the estimate in the last frame's camera
    rule_used: np.ndarray  # (S, K) estimator names: none / single / mean / median / kalman / rs-temporal
    n_used: np.ndarray  # (S, K) samples or measurements that entered the fusion
    sigma_m: np.ndarray  # (S, K) spread of the fused samples (array rules) or filter std (kalman)
    status: np.ndarray  # (S, K) int8 Status codes

    def status_names(self) -> np.ndarray:
        return np.asarray(STATUS_NAMES, dtype=object)[self.status]


def _status(uv_any: np.ndarray, uv_needed: np.ndarray, has_depth: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    """Status codes (S, K) from: pixel in some frame, pixel where needed, any valid depth, finite estimate."""
    code = np.full(uv_any.shape, Status.OK, np.int8)
    code[~np.isfinite(estimate).all(axis=-1)] = Status.INCONSISTENT
    code[~has_depth] = Status.NO_DEPTH
    code[~uv_needed] = Status.TRACK_LOST
    code[~uv_any] = Status.NOT_REPORTED
    return code


def fuse_window(uv_px: np.ndarray, consistent: np.ndarray, samples_m: np.ndarray, T_world_camera: np.ndarray,
                times_s: np.ndarray, camera: CameraModel, config: LocalizeConfig,
                rs_depth_m: np.ndarray | None = None) -> FusedKeypoints:
    """Fuse one window: pixels (S, K, N, 2), 2-D-consistent frames (S, K, N), depth samples (S, K, N) from
    :func:`sample_frames`, camera poses (N, 4, 4) and times (N,) -> keypoints at the last frame.

    ``rs-temporal`` takes its depths (S, K) from the SDK filter (``rs_depth_m``, sampled at the last pixel).
    """
    uv = np.asarray(uv_px, float)
    T = np.asarray(T_world_camera, float)
    s, k, n = uv.shape[:3]
    finite_uv = np.isfinite(uv).all(axis=-1)
    samples = np.where(finite_uv, samples_m, np.nan)
    has_depth = np.asarray(np.isfinite(samples).any(axis=-1))
    radius = stem_radius_per_keypoint(k, config)
    R_wc, t_wc = T[:, :3, :3], T[:, :3, 3]
    if config.rule == KALMAN_RULE:
        cam = deproject_to_axis(camera.intrinsics, uv, samples, radius[:, None])  # (S, K, N, 3)
        world = np.einsum("nij,sknj->skni", R_wc, cam) + t_wc
        z_cam = cam[..., 2]
        keep = nearest_cluster(z_cam, max(config.cluster_gap_m, 2 * config.max_speed_m_s / camera.fps),
                               temporal_cluster_count(np.isfinite(z_cam).sum(axis=-1), n, config))
        keep &= stem_length_plausible(np.where(keep[..., None], world, np.nan), config.stem_pairs,
                                      config.stem_length_tolerance, config.stem_length_floor_m)
        cov = measurement_covariance(cam, R_wc, camera, config)
        kf = kalman_fuse(world, keep, times_s, cov, config)
        est, vel = kf.position, kf.velocity
        took = keep & np.isfinite(world).all(axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(took[..., None], world, 0.0).sum(axis=-2) / took.sum(axis=-1)[..., None]
        mean = np.where(np.isfinite(est), mean, np.nan)
        n_used, sigma = kf.n_used, kf.sigma_m
        rule_used = np.where(np.isfinite(est).all(axis=-1), KALMAN_RULE, "none").astype(object)
        status = _status(finite_uv.any(axis=-1), finite_uv.any(axis=-1), has_depth, est)
    else:
        last_uv = uv[..., -1, :]
        if config.rule == RS_TEMPORAL_RULE:
            if rs_depth_m is None:
                raise LocalizeError("rs_depth_m", None, "rule 'rs-temporal' needs the SDK filter's depths")
            z = np.where(finite_uv[..., -1], rs_depth_m, np.nan)
            fused = fuse_depth(np.where(consistent, samples, np.nan), config.threshold_m, "mean")
            rule_used = np.where(np.isfinite(z), RS_TEMPORAL_RULE, "none").astype(object)
        else:
            fused = fuse_depth(np.where(consistent, samples, np.nan), config.threshold_m, config.rule,
                               k=config.scaled_k, focal_px=camera.depth_focal_px, baseline_m=camera.baseline_m,
                               subpixel_px=camera.subpixel_px)
            z = fused.d_hat
            rule_used = np.asarray(ESTIMATOR_NAMES, dtype=object)[fused.rule_used]
        cam = deproject_to_axis(camera.intrinsics, last_uv, z, radius)
        est = cam @ R_wc[-1].T + t_wc[-1]
        vel = np.where(np.isfinite(est), 0.0, np.nan)
        mean = est
        n_used, sigma = fused.n_valid, fused.sigma
        status = _status(finite_uv.any(axis=-1), finite_uv[..., -1], has_depth, est)
    depth = (est - t_wc[-1]) @ R_wc[-1][:, 2]
    return FusedKeypoints(est, vel, mean, depth, rule_used, np.asarray(n_used), np.asarray(sigma, float), status)




# ------------------------------------------------------------------ one target, online
def associate(detections: Sequence[Detection], predicted_px: np.ndarray, gate_px: float,
              pick_index: int) -> Detection | None:
    """The detection whose pick keypoint (else keypoint mean) is nearest the predicted pixel, within the gate."""
    best, best_d = None, gate_px
    for d in detections:
        kp = d.keypoints_px[pick_index]
        if not np.isfinite(kp).all():
            finite = np.isfinite(d.keypoints_px).all(axis=1)
            if not finite.any():
                continue
            kp = d.keypoints_px[finite].mean(axis=0)
        dist = float(np.linalg.norm(kp - predicted_px))
        if dist <= best_d:
            best, best_d = d, dist
    return best


def single_frame_world(camera: CameraModel, depth_z16: np.ndarray, T_world_camera: np.ndarray, uv_px: np.ndarray,
                       config: LocalizeConfig, window_px: int = 9, shoot_depth_m: float = 0.05) -> np.ndarray:
    """Rough world keypoints (K, 3) of one shoot's pixels (K, 2) from a single frame (the survey's placement).

    Depth per keypoint is the nearest surface cluster in a ``window_px`` window (thin stems show the
    background through most of a window at survey range); a keypoint without depth, or more than
    ``shoot_depth_m`` from the shoot's median depth, takes that median. NaN where nothing has depth.
    """
    cfg = dataclasses.replace(config, sample_window_px=window_px, depth_sampling="nearest-cluster")
    uv = np.asarray(uv_px, float)
    z = sample_frames(np.asarray(depth_z16)[None], uv[:, None, :], camera, cfg)[:, 0]
    finite = np.isfinite(z)
    if not finite.any():
        return np.full((len(uv), 3), np.nan)
    z_med = float(np.median(z[finite]))
    z = np.where(finite & (np.abs(z - z_med) <= shoot_depth_m), z, z_med)
    cam = deproject_to_axis(camera.intrinsics, uv, z, stem_radius_per_keypoint(len(uv), config))
    T = np.asarray(T_world_camera, float)
    return cam @ T[:3, :3].T + T[:3, 3]


@dataclass
class Localization:
    """One target's fused world keypoints (NaN = unknown) with the fusion's bookkeeping and the reason of a miss."""

    detected: bool
    detection: Detection | None
    keypoints_world: np.ndarray  # (K, 3) m at the last frame
    velocity_world: np.ndarray  # (K, 3) m/s (kalman), 0 for the array rules
    mean_world: np.ndarray  # (K, 3) m: mean of the window's accepted per-frame points (kalman; else = keypoints)
    tracks_px: np.ndarray  # (K, N, 2) NaN where lost
    consistent: np.ndarray  # (K, N) frames that passed the 2-D consistency check
    depth_m: np.ndarray  # (K,) planar depth in the last frame
    rule_used: list[str]  # (K,) estimator per keypoint
    frames_used: np.ndarray  # (K,) samples / measurements that entered the fusion
    sigma_m: np.ndarray  # (K,)
    status: np.ndarray  # (K,) Status codes
    reason: str = ""  # "" or why the target has no pick point ("gate miss", a STATUS_NAMES entry)

    @classmethod
    def missed(cls, n_keypoints: int, n_frames: int, reason: str) -> Localization:
        nan = np.full(n_keypoints, np.nan)
        return cls(False, None, np.full((n_keypoints, 3), np.nan), np.full((n_keypoints, 3), np.nan),
                   np.full((n_keypoints, 3), np.nan), np.full((n_keypoints, n_frames, 2), np.nan),
                   np.zeros((n_keypoints, n_frames), bool), nan,
                   ["none"] * n_keypoints, np.zeros(n_keypoints, int), nan.copy(),
                   np.full(n_keypoints, Status.NOT_REPORTED, np.int8), reason)


class TargetLocalizer:
    """The pipeline for one target on N captured frames: re-acquire, follow, sample, fuse, deproject, world."""

    def __init__(self, detector: Detector, camera: CameraModel, config: LocalizeConfig, pick_index: int,
                 rs_filter=None, stage: Callable[[str], Any] | None = None) -> None:
        self.detector = detector
        self.camera = camera
        self.config = config
        self.pick_index = pick_index
        self.rs_filter = rs_filter
        self.stage = stage or (lambda name: contextlib.nullcontext())
        self._cache: dict[Any, list[Detection]] = {}

    def detect(self, rgb: np.ndarray, context: Mapping[str, Any] | None) -> list[Detection]:
        """Detector output of one frame (``context``: per-frame extras, e.g. the oracle's ground truth).

        Results are kept per frame ``context["index"]`` for the frames of the last windows, so a sliding
        window (visual servoing) runs the detector once per new frame."""
        key = None if context is None else context.get("index")
        if key is not None and key in self._cache:
            return self._cache[key]
        with self.stage("perception"):
            out = self.detector.detect(rgb, context)
        if key is not None:
            if len(self._cache) >= 4 * self.config.frames:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = out
        return out

    def cached(self, index: Any) -> list[Detection] | None:
        """The detections of the frame with context ``index`` if they are still kept (never runs the detector)."""
        return self._cache.get(index)

    def reacquire(self, rgb: np.ndarray, context, T_world_camera: np.ndarray, predicted_world: np.ndarray,
                  gate_m: float) -> Detection | None:
        """A fresh detection of the target near its predicted world position (gate in metres at its depth)."""
        T = np.asarray(T_world_camera, float)
        p_cam = (np.asarray(predicted_world, float) - T[:3, 3]) @ T[:3, :3]
        if not p_cam[2] > 0:
            return None
        uv = project(self.camera.intrinsics, p_cam)
        gate_px = max(self.config.associate_gate_px, self.camera.intrinsics.fx * gate_m / p_cam[2])
        return associate(self.detect(rgb, context), uv, gate_px, self.pick_index)

    def localize(self, rgb: Sequence[np.ndarray], depth_z16: np.ndarray, T_world_camera: np.ndarray,
                 times_s: np.ndarray, contexts: Sequence[Any], predicted_world: np.ndarray,
                 gate_m: float = 0.0) -> Localization:
        """Localize the target predicted at ``predicted_world`` (3,) in N frames (oldest first).

        The first frame whose detections re-acquire the target starts its tracks (a frame where the detector
        misses it does not lose the window); the frames before it hold no keypoints."""
        cfg = self.config
        n = len(rgb)
        k = NUM_KEYPOINTS
        for t0 in range(n):
            det = self.reacquire(rgb[t0], contexts[t0], T_world_camera[t0], predicted_world, gate_m)
            if det is not None:
                break
        else:
            return Localization.missed(k, n, "gate miss")
        kp0 = det.keypoints_px[None]
        moved = None
        if cfg.ego_motion:
            T = np.asarray(T_world_camera, float)[t0:]  # (N - t0, 4, 4)
            # every keypoint at the target's planar depth: a keypoint's own depth sample often meets the background
            # behind a leaf tip, and the shoot's depth spread moves its pixels far less than the camera does
            z = np.einsum("ni,ni->n", np.asarray(predicted_world, float) - T[:, :3, 3], T[:, :3, 2])  # (N - t0,)
            moved = lambda t, uv: camera_motion_px(self.camera.intrinsics, T[t - 1], T[t], uv, z[t - 1])  # noqa: E731
        with self.stage("perception"):
            later = frame_keypoints(rgb[t0:], kp0, cfg, lambda t: self.detect(rgb[t0 + t], contexts[t0 + t]), moved)
            tracks = pad_tracks(later, t0)
        with self.stage("fusion"):
            depth = np.asarray(depth_z16)
            samples = np.where(tracks.valid, sample_frames(depth, tracks.uv_px, self.camera, cfg), np.nan)
            rs_depth = None
            if cfg.rule == RS_TEMPORAL_RULE:
                from perception.rs_temporal import rs_temporal_sample

                rs_depth = rs_temporal_sample(depth, tracks.uv_px[..., -1, :], self.rs_filter, cfg.sample_window_px)
            fused = fuse_window(tracks.uv_px, tracks.consistent, samples, T_world_camera, times_s, self.camera, cfg,
                                rs_depth)
        status = fused.status[0]
        reason = "" if status[self.pick_index] == Status.OK else STATUS_NAMES[status[self.pick_index]]
        return Localization(True, det, fused.world[0], fused.velocity[0], fused.window_mean[0], tracks.uv_px[0],
                            tracks.consistent[0],
                            fused.depth_m[0], [str(r) for r in fused.rule_used[0]], fused.n_used[0],
                            fused.sigma_m[0], status, reason)


def pad_tracks(tracks: TrackResult, frames: int) -> TrackResult:
    """Tracks (..., N, 2) preceded by `frames` frames without a position (NaN pixels, masks False)."""
    if frames == 0:
        return tracks
    widths = [(0, 0)] * (tracks.valid.ndim - 1) + [(frames, 0)]
    return TrackResult(np.pad(tracks.uv_px, widths + [(0, 0)], constant_values=np.nan),
                       np.pad(tracks.valid, widths, constant_values=False),
                       np.pad(tracks.consistent, widths, constant_values=False))


def camera_motion_px(intrinsics: Intrinsics, T_from: np.ndarray, T_to: np.ndarray, uv_px: np.ndarray,
                     depth_m: float) -> np.ndarray:
    """Where pixels (..., 2) at planar depth ``depth_m`` in the frame at pose T_from move in the frame at T_to
    (the camera's own motion; unchanged where the poses are equal, the depth is unknown or the point leaves)."""
    uv = np.asarray(uv_px, float)
    if np.array_equal(T_from, T_to) or not depth_m > 0:
        return uv
    out = reproject(intrinsics, T_from, T_to, uv, depth_m)
    return np.where(np.isfinite(out), out, uv)


def frame_keypoints(frames_rgb, keypoints0_px: np.ndarray, config: LocalizeConfig, detect_frame,
                    predict_px: Callable[[int, np.ndarray], np.ndarray] | None = None) -> TrackResult:
    """Per-frame pixels (S, K, N, 2) of shoots detected at frame 0: refreshed by a detection in every frame
    (``keypoints="redetect"``; ``detect_frame(t)`` gives frame t's detections; ``predict_px`` carries frame t-1's
    pixels into frame t, see :func:`perception.tracking.follow`) or LK-tracked (``"track"``)."""
    if config.keypoints == "track":
        return track(list(frames_rgb), keypoints0_px, config.tracker)
    dets: list[list[np.ndarray]] = [[]] + [[d.keypoints_px for d in detect_frame(t)] for t in range(1, len(frames_rgb))]
    return follow(list(frames_rgb), keypoints0_px, dets, config.tracker, predict_px)[0]

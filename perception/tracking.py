"""Inter-frame keypoint tracking over an N-frame window, with the paper's consistency check.

Three methods give per keypoint an (N, 2) pixel track and a ``valid`` mask:

* ``lk``: pyramidal Lucas-Kanade (cv2.calcOpticalFlowPyrLK), chained frame to frame, with a
  forward-backward check. A point that fails the check is dropped for the rest of the window.
* ``redetect``: per-frame detections, associated to the previous positions by mean keypoint distance
  (Hungarian assignment with a gate).
* ``loftr``: kornia's LoFTR matcher. Weights come only from a local file. A point moves by the median
  flow of the matches within a radius of it.

:func:`consistency_mask` then flags frames whose depth sample must be discarded: a displacement from
the previous frame above epsilon (3 px in the paper), or "abnormal jitter", a displacement above
median + max(jitter_k * 1.4826 * MAD, jitter_min_px) of that track's displacements (1.4826 * MAD
estimates the std of Gaussian motion noise robustly).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from perception.checks import Checked, Number, OneOf, fraction, integer, non_negative, positive, spec
from perception.errors import ConfigError, WeightsError
from perception.fusion import median_of_valid
from perception.keypoints import NUM_KEYPOINTS

METHODS: tuple[str, ...] = ("lk", "redetect", "loftr")
MAD_TO_SIGMA = 1.4826  # std of a Gaussian per unit of median absolute deviation
MIN_JITTER_SAMPLES = 3  # a track needs this many displacements before the jitter test applies
UNMATCHED_COST = 1e12  # stands in for "no keypoint in common" in the assignment cost matrix


class TrackerError(ConfigError):
    """A tracker setting, frame sequence, keypoint array or weights file holds a bad value."""


@dataclass(frozen=True)
class TrackerConfig(Checked):
    """Settings of the keypoint tracker and of the consistency check (pixels unless named otherwise)."""

    ERROR = TrackerError
    method: str = spec("lk", OneOf(METHODS), "lk, redetect or loftr")
    epsilon_px: float = spec(3.0, positive("px"), "paper: a frame moving more than this from the previous one is "
                                                  "discarded")
    jitter_k: float = spec(3.0, positive(), "jitter threshold in robust stds (1.4826 * MAD) above the median "
                                            "displacement")
    jitter_min_px: float = spec(1.0, non_negative("px"), "... but never closer than this to the median")
    win_size_px: int = spec(21, Number(3, 301, integer=True, unit="px"), "LK window side (odd)")
    max_level: int = spec(3, integer(0, 10), "LK pyramid levels above the base")
    fb_max_px: float = spec(1.0, positive("px"), "LK forward-backward error above which a point is lost")
    lk_max_iter: int = spec(30, integer(1, 10_000), "LK iterations")
    lk_eps_px: float = spec(0.01, positive("px"), "LK convergence step")
    associate_max_px: float = spec(20.0, positive("px"), "redetect: farthest mean keypoint distance accepted as the "
                                                         "same shoot")
    match_radius_px: float = spec(16.0, positive("px"), "loftr: matches within this radius of a keypoint move it")
    min_matches: int = spec(3, integer(1), "loftr: fewer matches near a keypoint lose it")
    loftr_confidence: float = spec(0.5, fraction(), "loftr: matches below this confidence are ignored")
    loftr_weights: str | Path | None = None  # local LoFTR checkpoint; nothing is ever downloaded

    def check(self) -> None:
        if self.win_size_px % 2 == 0:
            raise TrackerError("win_size_px", self.win_size_px, "must be an odd integer >= 3")


class TrackResult(NamedTuple):
    """Tracks of keypoints (...): pixels (..., N, 2) NaN where lost, and masks (..., N)."""

    uv_px: np.ndarray
    valid: np.ndarray  # the tracker has a position in this frame
    consistent: np.ndarray  # valid and passes the epsilon and jitter checks: its depth sample may be used


def consistency_mask(uv_px: np.ndarray, valid: np.ndarray, epsilon_px: float = 3.0, jitter_k: float = 3.0,
                     jitter_min_px: float = 1.0) -> np.ndarray:
    """Flag per frame (..., N) the valid positions whose displacement passes the epsilon and jitter tests."""
    uv = np.asarray(uv_px, dtype=float)
    valid = np.asarray(valid, dtype=bool)
    step = np.linalg.norm(np.diff(uv, axis=-2), axis=-1)  # (..., N-1), displacement into frame t
    has_step = valid[..., 1:] & valid[..., :-1] & np.isfinite(step)
    med = median_of_valid(step, has_step)
    mad = median_of_valid(np.abs(step - med[..., None]), has_step)
    limit = med + np.maximum(jitter_k * MAD_TO_SIGMA * mad, jitter_min_px)
    enough = has_step.sum(axis=-1) >= MIN_JITTER_SAMPLES
    jitter = has_step & enough[..., None] & (step > limit[..., None])
    jump = has_step & (step > epsilon_px)
    consistent = valid.copy()
    consistent[..., 1:] &= ~(jump | jitter)
    return consistent


def _gray(frame: np.ndarray, shape: tuple[int, ...] | None) -> np.ndarray:
    """8-bit grey image of an RGB (H, W, 3) or grey (H, W) uint8 frame of the expected ``shape``."""
    f = np.asarray(frame)
    if f.dtype != np.uint8 or f.ndim not in (2, 3) or (f.ndim == 3 and f.shape[2] != 3):
        raise TrackerError("frames_rgb", f"{f.dtype} shape {f.shape}", "frames must be uint8 (H, W, 3) RGB or (H, W)")
    if shape is not None and f.shape[:2] != shape:
        raise TrackerError("frames_rgb", f"shape {f.shape}", f"all frames must be {shape[0]}x{shape[1]}")
    return cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) if f.ndim == 3 else f


def _grays(frames_rgb: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Grey versions of all frames, checking they are at least one and share one size."""
    if len(frames_rgb) < 1:
        raise TrackerError("frames_rgb", 0, "needs at least one frame")
    first = _gray(frames_rgb[0], None)
    return [first] + [_gray(f, first.shape) for f in frames_rgb[1:]]


def _points(keypoints0_px: np.ndarray) -> np.ndarray:
    """Initial keypoints (..., 2) as a float array."""
    kp = np.asarray(keypoints0_px, dtype=float)
    if kp.ndim < 1 or kp.shape[-1] != 2:
        raise TrackerError("keypoints0_px", f"shape {kp.shape}", "keypoints need shape (..., 2)")
    return kp


def _inside(uv: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """True where a pixel (u, v) is finite and its nearest pixel centre is inside an image of ``shape``."""
    h, w = shape
    with np.errstate(invalid="ignore"):
        return (np.isfinite(uv).all(axis=-1) & (uv[..., 0] >= -0.5) & (uv[..., 0] < w - 0.5)
                & (uv[..., 1] >= -0.5) & (uv[..., 1] < h - 0.5))


def _chain(grays: list[np.ndarray], keypoints0: np.ndarray,
           step: Callable[[int, np.ndarray], tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Chain ``step(t, points at t-1) -> (points at t, ok)`` over frames; a lost point stays lost."""
    pts = keypoints0.reshape(-1, 2)
    uv = np.full((pts.shape[0], len(grays), 2), np.nan)
    valid = np.zeros((pts.shape[0], len(grays)), dtype=bool)
    valid[:, 0] = _inside(pts, grays[0].shape)
    uv[valid[:, 0], 0] = pts[valid[:, 0]]
    for t in range(1, len(grays)):
        idx = np.flatnonzero(valid[:, t - 1])
        if idx.size == 0:
            break
        moved, ok = step(t, uv[idx, t - 1])
        ok &= _inside(moved, grays[t].shape)
        uv[idx[ok], t] = moved[ok]
        valid[idx[ok], t] = True
    lead = keypoints0.shape[:-1]
    return uv.reshape(*lead, len(grays), 2), valid.reshape(*lead, len(grays))


def _result(uv: np.ndarray, valid: np.ndarray, config: TrackerConfig) -> TrackResult:
    """Package tracks with their consistency mask."""
    return TrackResult(uv, valid, consistency_mask(uv, valid, config.epsilon_px, config.jitter_k, config.jitter_min_px))


def track_lk(frames_rgb: Sequence[np.ndarray], keypoints0_px: np.ndarray,
             config: TrackerConfig = TrackerConfig()) -> TrackResult:
    """Track keypoints (..., 2) of frame 0 through the frames with pyramidal LK and a forward-backward check."""
    grays = _grays(frames_rgb)
    kp = _points(keypoints0_px)
    return _result(*_chain(grays, kp, lambda t, p: lk_step(grays[t - 1], grays[t], p, config)), config)


def flow_from_matches(points_px: np.ndarray, matches0_px: np.ndarray, matches1_px: np.ndarray,
                      radius_px: float, min_matches: int) -> tuple[np.ndarray, np.ndarray]:
    """Move points (P, 2) by the median flow of matches (M, 2)->(M, 2) within radius; ok where >= min_matches."""
    p = np.asarray(points_px, dtype=float).reshape(-1, 2)
    m0 = np.asarray(matches0_px, dtype=float).reshape(-1, 2)
    flow = np.asarray(matches1_px, dtype=float).reshape(-1, 2) - m0
    near = np.linalg.norm(p[:, None, :] - m0[None, :, :], axis=-1) <= radius_px  # (P, M)
    count = near.sum(axis=1)
    median = np.stack([median_of_valid(np.broadcast_to(flow[:, i], near.shape), near) for i in range(2)], axis=-1)
    ok = count >= min_matches
    return np.where(ok[:, None], p + median, np.nan), ok


def load_loftr(weights_path: str | Path | None) -> Any:
    """Build kornia's LoFTR in eval mode with weights from a local checkpoint (bare, state_dict, matcher.)."""
    if weights_path is None:
        raise TrackerError("loftr_weights", None, "LoFTR needs a local weights file: pass --loftr-weights FILE "
                           "(TrackerConfig.loftr_weights); teasim never downloads weights")
    path = Path(weights_path)
    from kornia.feature import LoFTR

    from perception.train.weights import load_file  # the one weights loader (weights_only=True)

    try:
        checkpoint = load_file(path)
    except WeightsError as exc:
        raise TrackerError("loftr_weights", str(path), str(exc).removeprefix(f"{path}: ")) from None
    state = checkpoint.get("state_dict", checkpoint) if isinstance(checkpoint, Mapping) else None
    if not isinstance(state, Mapping):
        raise TrackerError("loftr_weights", str(path), "holds no state dict")
    state = {key.removeprefix("matcher."): value for key, value in state.items()}
    matcher = LoFTR(pretrained=None)
    try:
        matcher.load_state_dict(state)
    except RuntimeError as exc:
        raise TrackerError("loftr_weights", str(path), f"does not fit LoFTR: {str(exc)[:300]}") from exc
    return matcher.eval()


def _numpy(x: Any) -> np.ndarray:
    """A torch tensor or array-like as a numpy array."""
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def track_loftr(frames_rgb: Sequence[np.ndarray], keypoints0_px: np.ndarray, config: TrackerConfig = TrackerConfig(),
                matcher: Callable[[dict], Mapping[str, Any]] | None = None) -> TrackResult:
    """Track keypoints (..., 2) by LoFTR matches between consecutive frames (median flow within a radius)."""
    grays = _grays(frames_rgb)
    kp = _points(keypoints0_px)
    net = load_loftr(config.loftr_weights) if matcher is None else matcher
    import torch

    def step(t: int, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Match frames t-1 and t and move the points by the nearby matches' median flow."""
        pair = {f"image{i}": torch.from_numpy(grays[t - 1 + i]).float()[None, None] / 255.0 for i in range(2)}
        with torch.inference_mode():
            out = net(pair)
        keep = _numpy(out["confidence"]).ravel() >= config.loftr_confidence
        return flow_from_matches(p, _numpy(out["keypoints0"])[keep], _numpy(out["keypoints1"])[keep],
                                 config.match_radius_px, config.min_matches)

    return _result(*_chain(grays, kp, step), config)


def _detections_array(frame_detections: Any) -> np.ndarray:
    """One frame's detections as an (M, 8, 2) array (accepts an array or a list of perception Detections)."""
    if isinstance(frame_detections, (list, tuple)) and frame_detections and hasattr(frame_detections[0],
                                                                                      "keypoints_px"):
        frame_detections = [d.keypoints_px for d in frame_detections]
    det = np.asarray(frame_detections, dtype=float)
    if det.size == 0:
        return np.zeros((0, NUM_KEYPOINTS, 2))
    if det.ndim != 3 or det.shape[1:] != (NUM_KEYPOINTS, 2):
        raise TrackerError("detections", f"shape {det.shape}", f"each frame needs shape (M, {NUM_KEYPOINTS}, 2)")
    return det


def mean_keypoint_distance(a_px: np.ndarray, b_px: np.ndarray) -> np.ndarray:
    """Mean distance over keypoints finite in both, for shoots (S, K, 2) x (M, K, 2) -> (S, M); inf if none shared."""
    d = np.linalg.norm(a_px[:, None] - b_px[None, :], axis=-1)  # (S, M, K), NaN where either is missing
    shared = np.isfinite(d)
    n = shared.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.where(shared, d, 0.0).sum(axis=-1) / np.maximum(n, 1), np.inf)


def associate_detections(keypoints0_px: np.ndarray, detections: Sequence[Any],
                         config: TrackerConfig = TrackerConfig()) -> TrackResult:
    """Build tracks of shoots (S, 8, 2) from per-frame detections ((M_t, 8, 2) each) by Hungarian assignment."""
    kp = _points(keypoints0_px)
    if kp.ndim != 3 or kp.shape[1] != NUM_KEYPOINTS:
        raise TrackerError("keypoints0_px", f"shape {kp.shape}", f"redetect needs shoots (S, {NUM_KEYPOINTS}, 2)")
    if len(detections) < 1:
        raise TrackerError("detections", 0, "needs one detection array per frame")
    s, n = kp.shape[0], len(detections)
    uv = np.full((s, NUM_KEYPOINTS, n, 2), np.nan)
    ref = kp.copy()  # last known position of each keypoint
    for t, frame_detections in enumerate(detections):
        det = _detections_array(frame_detections)
        cost = mean_keypoint_distance(ref, det)
        rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, UNMATCHED_COST))
        for r, c in zip(rows, cols):
            if cost[r, c] <= config.associate_max_px:
                uv[r, :, t] = det[c]
        seen = np.isfinite(uv[:, :, t]).all(axis=-1)
        ref[seen] = uv[:, :, t][seen]
    valid = np.isfinite(uv).all(axis=-1)
    return _result(uv, valid, config)


SOURCE_NONE, SOURCE_DETECTED, SOURCE_BRIDGED = 0, 1, 2  # where a followed keypoint's pixel came from


def lk_step(gray0: np.ndarray, gray1: np.ndarray, points_px: np.ndarray,
            config: TrackerConfig = TrackerConfig(), guess_px: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One pyramidal LK step of points (P, 2) from gray0 to gray1, checked by tracking back: (moved, ok).
    ``guess_px`` (P, 2), where finite, is where the search in gray1 starts (else at the points themselves)."""
    lk: dict[str, Any] = dict(winSize=(config.win_size_px, config.win_size_px), maxLevel=config.max_level,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, config.lk_max_iter, config.lk_eps_px))
    p0 = np.asarray(points_px, float).astype(np.float32).reshape(-1, 1, 2)
    if guess_px is None:
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(gray0, gray1, p0, None, **lk)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(gray1, gray0, p1, None, **lk)
    else:  # forward from the guess, back from the points themselves (OpenCV writes each result into its start array)
        g = np.asarray(guess_px, float).reshape(-1, 1, 2)
        start = np.where(np.isfinite(g), g, p0).astype(np.float32)
        initial = dict(flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(gray0, gray1, p0, start, **initial)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(gray1, gray0, p1, p0.copy(), **initial)
    fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=-1)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb <= config.fb_max_px)
    return p1.reshape(-1, 2).astype(float), ok


def follow(frames_rgb: Sequence[np.ndarray], keypoints0_px: np.ndarray, detections: Sequence[Any],
           config: TrackerConfig = TrackerConfig(),
           predict_px: Callable[[int, np.ndarray], np.ndarray] | None = None) -> tuple[TrackResult, np.ndarray]:
    """Keypoints of shoots (S, 8, 2) at frame 0 refreshed in every frame by that frame's detections.

    In frame t each shoot takes the detection nearest (mean keypoint distance, Hungarian, gated at
    ``associate_max_px``) to its pixels in frame t-1; a keypoint the matched detection lacks, or of
    a shoot no detection matched, is bridged by one LK step from frame t-1. A lost keypoint comes
    back as soon as a detection reports it again, so one bad frame never loses the rest of the window.
    ``predict_px(t, uv)``, if given, maps pixels (..., 2) of frame t-1 to where they should be in frame t
    (the camera's own motion): detections are matched to those pixels and LK starts its search there.
    Returns the tracks and the source (S, 8, N): SOURCE_DETECTED, SOURCE_BRIDGED or SOURCE_NONE.
    """
    grays = _grays(frames_rgb)
    kp = _points(keypoints0_px)
    if kp.ndim != 3 or kp.shape[1] != NUM_KEYPOINTS:
        raise TrackerError("keypoints0_px", f"shape {kp.shape}", f"follow needs shoots (S, {NUM_KEYPOINTS}, 2)")
    if len(detections) != len(grays):
        raise TrackerError("detections", len(detections), f"needs one entry per frame ({len(grays)})")
    s, n = kp.shape[0], len(grays)
    uv = np.full((s, NUM_KEYPOINTS, n, 2), np.nan)
    source = np.zeros((s, NUM_KEYPOINTS, n), np.int8)
    first = _inside(kp, grays[0].shape)
    uv[first, 0] = kp[first]
    source[first, 0] = SOURCE_DETECTED
    ref = np.where(first[..., None], kp, np.nan)  # last known pixel of every keypoint
    for t in range(1, n):
        det = _detections_array(detections[t])
        expected = ref if predict_px is None else predict_px(t, ref)  # (S, 8, 2)
        if len(det) and s:
            cost = mean_keypoint_distance(expected, det)
            rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, UNMATCHED_COST))
            for r, c in zip(rows, cols):
                if cost[r, c] <= config.associate_max_px:
                    found = _inside(det[c], grays[t].shape)
                    uv[r, found, t] = det[c][found]
                    source[r, found, t] = SOURCE_DETECTED
        gap = ~np.isfinite(uv[:, :, t]).all(axis=-1) & np.isfinite(uv[:, :, t - 1]).all(axis=-1)
        if gap.any():
            guess = None if predict_px is None else expected[gap]  # frame t-1's pixels are ref's there
            moved, ok = lk_step(grays[t - 1], grays[t], uv[:, :, t - 1][gap], config, guess)
            ok &= _inside(moved, grays[t].shape)
            idx = np.argwhere(gap)[ok]
            uv[idx[:, 0], idx[:, 1], t] = moved[ok]
            source[idx[:, 0], idx[:, 1], t] = SOURCE_BRIDGED
        seen = np.isfinite(uv[:, :, t]).all(axis=-1)
        ref[seen] = uv[:, :, t][seen]
    return _result(uv, np.isfinite(uv).all(axis=-1), config), source


def track(frames_rgb: Sequence[np.ndarray], keypoints0_px: np.ndarray, config: TrackerConfig = TrackerConfig(),
          detections: Sequence[Any] | None = None) -> TrackResult:
    """Track keypoints (..., 2) of frame 0 through RGB frames with ``config.method``; redetect needs detections."""
    if config.method == "lk":
        return track_lk(frames_rgb, keypoints0_px, config)
    if config.method == "loftr":
        return track_loftr(frames_rgb, keypoints0_px, config)
    if detections is None:
        raise TrackerError("detections", None, "method 'redetect' needs one (M, 8, 2) detection array per frame")
    if len(detections) != len(frames_rgb):
        raise TrackerError("detections", len(detections), f"needs one entry per frame ({len(frames_rgb)})")
    return associate_detections(keypoints0_px, detections, config)

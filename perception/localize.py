"""Picking-point localization over one recording window: detect, track, sample, fuse, deproject, score.

For a window of N frames ending at frame ``end`` (frames ``end - N + 1 .. end``, oldest first):

1. the detector runs on the window's first frame (the oracle by default; any :class:`Detector`);
2. the 8 keypoints of every detected shoot are tracked through the N frames (LK by default);
3. each depth frame is sampled at the tracked pixel; samples of frames the consistency check
   rejects (displacement > epsilon = 3 px, or abnormal jitter) are discarded;
4. the N samples are fused by a rule of :data:`perception.fusion.RULES` (``rs-temporal`` runs the
   SDK filter on the same N depth frames and samples its last output);
5. the last frame's tracked pixel and the fused depth are deprojected with the recording's
   intrinsics and moved to the world with that frame's ``T_world_camera``;
6. errors are taken against the ground truth at the last frame, and against the window's mean.

The keypoints scored ("with ground truth") are those of every shoot whose ground-truth visibility
is > 0 at the detection frame; one that was not detected, was lost by the tracker or got no valid
depth has error NaN: a miss, which PCK counts as a failure and OKS as 0 (docs/metrics.md).

:func:`observe_window` does steps 1-3 once; :func:`slice_observation` takes the last n frames of an
observation (recomputing the consistency check on them) so that ``teasim sweep`` compares every
(rule, N, T) on identical frames; :func:`estimate_depth` and :func:`evaluate` do steps 4-6.
Shapes: S shoots of the scene (ground-truth order), K = 8 keypoints, N frames.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from perception.deproject import Intrinsics, camera_to_world, deproject
from perception.depth_sampling import sample_depth
from perception.detector import Detection, Detector, OracleConfig, OracleDetector
from perception.fusion import ARRAY_RULES, RS_TEMPORAL_RULE, RULES, fuse_depth
from perception.metrics3d import DEFAULT_OKS_K, keypoint_errors_mm, oks, shoot_scale_mm
from perception.rs_temporal import RsTemporalConfig, RsTemporalFilter, rs_temporal_sample
from perception.tracking import TrackerConfig, TrackResult, consistency_mask, mean_keypoint_distance, track
from sim.errors import ConfigError
from sim.keypoints import NUM_KEYPOINTS
from sim.recording import Recording

DETECTORS: tuple[str, ...] = ("oracle", "ecs-tea")  # names `make_detector` builds
MATCH_GATE_PX = 20.0  # farthest mean keypoint distance at which a detection is taken for a ground-truth shoot


class LocalizeError(ConfigError):
    """A localization setting, window or detector choice holds a bad value."""


@dataclass(frozen=True)
class CameraModel:
    """What localization needs of camera.json: colour intrinsics, depth scale and the stereo noise parameters."""

    intrinsics: Intrinsics
    depth_scale_m: float = 0.001
    depth_focal_px: float = 383.0  # the depth imager's focal length (adaptive-scaled RMS, rs-temporal delta)
    baseline_m: float = 0.05
    subpixel_px: float = 0.08
    fps: float = 90.0

    @classmethod
    def from_json(cls, camera: Mapping[str, Any]) -> "CameraModel":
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
class LocalizeConfig:
    """One localization setting: window length, fusion rule and threshold, tracker and depth sampling."""

    frames: int = 10  # N, window length in frames
    threshold_m: float = 0.01  # T of the adaptive rules (ignored by the others)
    rule: str = "adaptive"
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    sample_window_px: int = 1  # 1 = the paper's single-pixel sample
    scaled_k: float = 3.0  # k of adaptive-scaled: T(z) = max(T, k * RMS(z))
    rs_temporal: RsTemporalConfig = field(default_factory=RsTemporalConfig)  # alpha, delta, persistence
    depth_range_m: tuple[float, float] | None = None  # score only keypoints at this true depth (None = all)

    def __post_init__(self) -> None:
        """Check the fields that the modules below do not check themselves."""
        check_frames("frames", self.frames)
        check_rule("rule", self.rule)
        check_threshold("threshold_m", self.threshold_m)
        if self.depth_range_m is not None:
            check_depth_range("depth_range_m", self.depth_range_m)


def check_depth_range(name: str, value: Any) -> tuple[float, float]:
    """Raise LocalizeError unless ``value`` is a (low, high) pair of depths with 0 <= low <= high."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise LocalizeError(name, value, "needs two depths LOW HIGH in metres") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo <= hi):
        raise LocalizeError(name, value, "needs finite depths with 0 <= LOW <= HIGH (metres)")
    return lo, hi


def check_frames(name: str, value: Any) -> int:
    """Raise LocalizeError unless ``value`` is an integer window length >= 1."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise LocalizeError(name, value, "the window length N must be an integer >= 1 frame")
    return int(value)


def check_rule(name: str, value: Any) -> str:
    """Raise LocalizeError unless ``value`` is one of RULES."""
    if value not in RULES:
        raise LocalizeError(name, value, f"unknown fusion rule; choose from {' '.join(RULES)}")
    return value


def check_threshold(name: str, value: Any) -> float:
    """Raise LocalizeError unless ``value`` is a finite threshold >= 0 m."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not np.isfinite(value) or value < 0:
        raise LocalizeError(name, value, "the fusion threshold T must be a finite number >= 0 (metres)")
    return float(value)


def make_detector(name: str = "oracle", *, pixel_noise_px: float = 1.0, miss_rate: float = 0.0,
                  seed: int = 0, weights: str | Path | None = None) -> Detector:
    """A detector by name (``DETECTORS``): ``oracle`` = ground truth + Gaussian pixel noise and misses;
    ``ecs-tea`` = the trained model of ``weights`` (default: the shipped assets/weights/ecs-tea.pt)."""
    if name == "oracle":
        return OracleDetector(OracleConfig(pixel_noise_px=pixel_noise_px, miss_rate=miss_rate, seed=seed))
    if name == "ecs-tea":
        from perception.ecs_tea_detector import DEFAULT_WEIGHTS, EcsTeaDetector

        path = Path(weights) if weights is not None else DEFAULT_WEIGHTS
        if not path.is_file():
            raise LocalizeError("weights", str(path), "no such file: ECS-Tea needs trained weights")
        return EcsTeaDetector(path)
    raise LocalizeError("detector", name, f"unknown detector; choose from {' '.join(DETECTORS)}")


def recording_detector_seed(base_seed: int, recording_seed: int) -> int:
    """A detector seed per recording, so recordings sharing frame indices and shoot ids get different noise."""
    return int(np.random.SeedSequence([int(base_seed), int(recording_seed)]).generate_state(1)[0])


@dataclass(frozen=True, eq=False)
class Window:
    """N consecutive frames of a recording (oldest first) and their ground truth (S shoots, ground-truth order)."""

    start: int  # first frame index
    end: int  # last frame index (inclusive): the frame the estimate is for
    rgb: np.ndarray  # (N, H, W, 3) uint8
    depth_z16: np.ndarray  # (N, H, W) uint16, 0 = invalid
    T_world_camera: np.ndarray  # (N, 4, 4)
    entries: tuple[dict, ...]  # the N ground_truth.json frame entries
    shoot_ids: np.ndarray  # (S,)
    keypoints_world: np.ndarray  # (N, S, 8, 3) m
    keypoints_px: np.ndarray  # (N, S, 8, 2)
    visibility: np.ndarray  # (N, S, 8) COCO flags

    def __len__(self) -> int:
        return self.rgb.shape[0]


def load_window(recording: Recording, end: int, n_frames: int) -> Window:
    """Read frames ``end - n_frames + 1 .. end`` of a recording with their ground truth."""
    n = check_frames("n_frames", n_frames)
    if isinstance(end, bool) or not isinstance(end, (int, np.integer)) or not n - 1 <= end < len(recording):
        raise LocalizeError("end", end, f"a {n}-frame window must end in [{n - 1}, {len(recording) - 1}] "
                                        f"({recording.root} has {len(recording)} frames)")
    start = int(end) - n + 1
    entries = tuple(recording.frames[start:end + 1])
    ids = np.array([s["id"] for s in entries[0]["shoots"]], dtype=int)
    for e in entries:
        if [s["id"] for s in e["shoots"]] != ids.tolist():
            raise LocalizeError("recording", str(recording.root), f"frame {e['index']} lists other shoots than "
                                                                  f"frame {start}")
    gt = lambda key: np.array([[s[key] for s in e["shoots"]] for e in entries], dtype=float)  # noqa: E731
    return Window(start=start, end=int(end),
                  rgb=np.stack([recording.rgb(k) for k in range(start, end + 1)]),
                  depth_z16=np.stack([recording.depth_z16(k) for k in range(start, end + 1)]),
                  T_world_camera=np.array([e["T_world_camera"] for e in entries], dtype=float),
                  entries=entries, shoot_ids=ids, keypoints_world=gt("keypoints_world").reshape(n, -1, NUM_KEYPOINTS, 3),
                  keypoints_px=gt("keypoints_px").reshape(n, -1, NUM_KEYPOINTS, 2),
                  visibility=gt("visibility").reshape(n, -1, NUM_KEYPOINTS))


def match_detections(detections: Sequence[Detection], shoot_ids: np.ndarray, truth_px: np.ndarray,
                     gate_px: float = MATCH_GATE_PX) -> np.ndarray:
    """Keypoints (S, 8, 2) of the detection taken for each ground-truth shoot (NaN if none).

    A detection carrying a ``shoot_id`` (the oracle) goes to that shoot; the others are assigned by
    mean keypoint distance to ``truth_px`` (S, 8, 2) (Hungarian, gated at ``gate_px``).
    """
    out = np.full((len(shoot_ids), NUM_KEYPOINTS, 2), np.nan)
    row_of = {int(s): i for i, s in enumerate(shoot_ids)}
    anonymous = []
    for d in detections:
        if d.shoot_id is not None and int(d.shoot_id) in row_of:
            out[row_of[int(d.shoot_id)]] = d.keypoints_px
        else:
            anonymous.append(d.keypoints_px)
    free = np.flatnonzero(~np.isfinite(out).any(axis=(1, 2)))
    if anonymous and free.size:
        cost = mean_keypoint_distance(np.asarray(truth_px, float)[free], np.stack(anonymous))
        rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e12))
        for r, c in zip(rows, cols):
            if cost[r, c] <= gate_px:
                out[free[r]] = anonymous[c]
    return out


@dataclass(frozen=True, eq=False)
class Observation:
    """Steps 1-3 of one window: detections, tracks, and depth samples (S, 8, N) before and after the check."""

    window: Window
    keypoints0_px: np.ndarray  # (S, 8, 2) detections at the first frame, NaN = not detected
    has_truth: np.ndarray  # (S, 8) scored keypoints: visibility > 0 at the detection frame
    tracks: TrackResult  # uv_px (S, 8, N, 2), valid and consistent (S, 8, N)
    raw_samples_m: np.ndarray  # (S, 8, N) depth at the tracked pixels, NaN = no depth or not tracked
    samples_m: np.ndarray  # (S, 8, N) raw samples with the consistency-rejected frames set NaN

    @property
    def rejected(self) -> np.ndarray:
        """(S, 8, N) tracked frames the consistency check rejected."""
        return self.tracks.valid & ~self.tracks.consistent


def scored_keypoints(window: Window, depth_range_m: tuple[float, float] | None = None) -> np.ndarray:
    """(S, 8) keypoints scored: visibility > 0 at the window's first frame (and true depth in the range)."""
    scored = window.visibility[0] > 0
    if depth_range_m is not None:
        T = window.T_world_camera[0]
        z = (window.keypoints_world[0] - T[:3, 3]) @ T[:3, 2]
        scored &= (z >= depth_range_m[0]) & (z <= depth_range_m[1])
    return scored


def observe_window(recording: Recording, end: int, n_frames: int, detector: Detector,
                   tracker: TrackerConfig = TrackerConfig(), sample_window_px: int = 1,
                   camera: CameraModel | None = None,
                   depth_range_m: tuple[float, float] | None = None) -> Observation:
    """Detect at the window's first frame, track through its N frames, and sample depth along the tracks.

    Keypoints are scored if visible at the detection frame and, with ``depth_range_m``, if their
    true depth there lies in that range (e.g. the 0.3-0.6 m working distance).
    """
    camera = camera or CameraModel.from_json(recording.camera)
    window = load_window(recording, end, n_frames)
    detections = detector.detect(window.rgb[0], window.entries[0])
    kp0 = match_detections(detections, window.shoot_ids, window.keypoints_px[0])
    detections_per_frame = None
    if tracker.method == "redetect":
        detections_per_frame = [[d.keypoints_px for d in detector.detect(window.rgb[t], window.entries[t])]
                                for t in range(len(window))]
    tracks = track(list(window.rgb), kp0, tracker, detections_per_frame)
    raw = sample_depth(window.depth_z16, tracks.uv_px, camera.depth_scale_m, sample_window_px)
    raw = np.where(tracks.valid, raw, np.nan)
    return Observation(window, kp0, scored_keypoints(window, depth_range_m), tracks, raw,
                       np.where(tracks.consistent, raw, np.nan))


def slice_observation(obs: Observation, n_frames: int, tracker: TrackerConfig = TrackerConfig()) -> Observation:
    """The last ``n_frames`` of an observation, with the consistency check recomputed on those frames only.

    Detections and the scored keypoints stay those of the full window's first frame, so every
    slice of one observation is scored on the same keypoints and the same last frame.
    """
    n = check_frames("n_frames", n_frames)
    if n > len(obs.window):
        raise LocalizeError("n_frames", n, f"cannot exceed the observed window's {len(obs.window)} frames")
    w = obs.window
    cut = slice(len(w) - n, None)
    window = dataclasses.replace(w, start=w.end - n + 1, rgb=w.rgb[cut], depth_z16=w.depth_z16[cut],
                                 T_world_camera=w.T_world_camera[cut], entries=w.entries[cut],
                                 keypoints_world=w.keypoints_world[cut], keypoints_px=w.keypoints_px[cut],
                                 visibility=w.visibility[cut])
    uv, valid = obs.tracks.uv_px[..., cut, :], obs.tracks.valid[..., cut]
    consistent = consistency_mask(uv, valid, tracker.epsilon_px, tracker.jitter_k, tracker.jitter_min_px)
    raw = obs.raw_samples_m[..., cut]
    return Observation(window, obs.keypoints0_px, obs.has_truth, TrackResult(uv, valid, consistent), raw,
                       np.where(consistent, raw, np.nan))


def fuse_samples(samples_m: np.ndarray, rule: str, threshold_m: float, camera: CameraModel,
                 scaled_k: float = 3.0) -> np.ndarray:
    """Fused depth (...) of samples (..., N) by an array rule, with the camera's stereo noise parameters."""
    if rule not in ARRAY_RULES:
        raise LocalizeError("rule", rule, f"not an array rule; choose from {' '.join(ARRAY_RULES)}")
    return fuse_depth(samples_m, threshold_m, rule, k=scaled_k, focal_px=camera.depth_focal_px,
                      baseline_m=camera.baseline_m, subpixel_px=camera.subpixel_px).d_hat


def estimate_depth(obs: Observation, rule: str, threshold_m: float, camera: CameraModel, scaled_k: float = 3.0,
                   rs_filter: RsTemporalFilter | None = None, sample_window_px: int = 1) -> np.ndarray:
    """Fused depth (S, 8) in metres of an observation by ``rule``; NaN where there is none.

    ``rs-temporal`` needs ``rs_filter`` (one per camera size, reset here per window); it filters the
    window's depth frames and samples the last output at the last tracked pixel (tracked keypoints only).
    """
    if rule != RS_TEMPORAL_RULE:
        return fuse_samples(obs.samples_m, rule, threshold_m, camera, scaled_k)
    if rs_filter is None:
        raise LocalizeError("rs_filter", None, "rule 'rs-temporal' needs an RsTemporalFilter for the recording")
    uv_last = obs.tracks.uv_px[..., -1, :]
    z = rs_temporal_sample(obs.window.depth_z16, uv_last, rs_filter, sample_window_px)
    return np.where(obs.tracks.valid[..., -1], z, np.nan)


def estimate_world(obs: Observation, depth_m: np.ndarray, camera: CameraModel) -> np.ndarray:
    """World points (S, 8, 3) from the last frame's tracked pixels and fused depths (S, 8); NaN = missed."""
    cam = deproject(camera.intrinsics, obs.tracks.uv_px[..., -1, :], depth_m)
    return camera_to_world(obs.window.T_world_camera[-1], cam)


@dataclass(frozen=True, eq=False)
class WindowResult:
    """Estimates and errors of one window (S shoots, 8 keypoints); errors NaN where missed or not scored."""

    end: int  # the frame the estimate is for
    n_frames: int
    shoot_ids: np.ndarray  # (S,)
    has_truth: np.ndarray  # (S, 8) scored keypoints
    estimate_world: np.ndarray  # (S, 8, 3) m
    truth_world: np.ndarray  # (S, 8, 3) m, ground truth at the last frame
    truth_mean_world: np.ndarray  # (S, 8, 3) m, mean ground truth over the window
    truth_depth_m: np.ndarray  # (S, 8) planar depth of the truth at the last frame
    errors_mm: np.ndarray  # (S, 8) vs truth_world; NaN where missed, and where not scored
    errors_vs_mean_mm: np.ndarray  # (S, 8) vs truth_mean_world
    oks: np.ndarray  # (S,) eq. 9 with s = the true bud_tip-pick_point distance; NaN for unscored shoots
    n_rejected: np.ndarray  # (S, 8) frames the consistency check rejected
    n_tracked: np.ndarray  # (S, 8) frames with a tracked position


def evaluate(obs: Observation, estimate_world_m: np.ndarray, oks_k: np.ndarray = DEFAULT_OKS_K) -> WindowResult:
    """Score world estimates (S, 8, 3) of an observation against the last frame's and the window-mean truth."""
    w = obs.window
    truth = w.keypoints_world[-1]
    mean = w.keypoints_world.mean(axis=0)
    T = w.T_world_camera[-1]
    depth = (truth - T[:3, 3]) @ T[:3, 2]
    scored = lambda e: np.where(obs.has_truth, e, np.nan)  # noqa: E731
    errors = scored(keypoint_errors_mm(estimate_world_m * 1000.0, truth * 1000.0))
    scored_shoot = obs.has_truth.any(axis=-1)
    scale = shoot_scale_mm(truth * 1000.0)
    o = np.full(len(w.shoot_ids), np.nan)
    if scored_shoot.any():
        o[scored_shoot] = oks(errors[scored_shoot], scale[scored_shoot], oks_k, obs.has_truth[scored_shoot])
    return WindowResult(end=w.end, n_frames=len(w), shoot_ids=w.shoot_ids, has_truth=obs.has_truth,
                        estimate_world=estimate_world_m, truth_world=truth, truth_mean_world=mean,
                        truth_depth_m=depth, errors_mm=errors,
                        errors_vs_mean_mm=scored(keypoint_errors_mm(estimate_world_m * 1000.0, mean * 1000.0)),
                        oks=o, n_rejected=obs.rejected.sum(axis=-1), n_tracked=obs.tracks.valid.sum(axis=-1))


def localize_window(recording: Recording, end: int, config: LocalizeConfig = LocalizeConfig(),
                    detector: Detector | None = None, rs_filter: RsTemporalFilter | None = None) -> WindowResult:
    """Localize the keypoints of every detected shoot at frame ``end`` from the N frames ending there.

    ``detector`` defaults to the oracle with 1 px noise seeded by the recording's seed; for
    ``rs-temporal`` a filter is built (and closed) here unless ``rs_filter`` is given.
    """
    camera = CameraModel.from_json(recording.camera)
    if detector is None:
        detector = make_detector("oracle", seed=recording_detector_seed(0, recording.ground_truth.get("seed", 0)))
    obs = observe_window(recording, end, config.frames, detector, config.tracker, config.sample_window_px, camera,
                         config.depth_range_m)
    own_filter = rs_filter is None and config.rule == RS_TEMPORAL_RULE
    if own_filter:
        rs_filter = RsTemporalFilter(camera.intrinsics, camera.rs_temporal_config(config.rs_temporal))
    try:
        depth = estimate_depth(obs, config.rule, config.threshold_m, camera, config.scaled_k, rs_filter,
                               config.sample_window_px)
    finally:
        if own_filter:
            rs_filter.close()
    return evaluate(obs, estimate_world(obs, depth, camera))

"""Picking-point localization over one recording window: detect, follow, sample, fuse, deproject, score.

For a window of N frames ending at frame ``end`` (frames ``end - N + 1 .. end``, oldest first):

1. the detector runs on the window's first frame (the oracle by default; any :class:`Detector`);
2. the 8 keypoints of every detected shoot get a pixel in every frame (``LocalizeConfig.keypoints``:
   re-detected in every frame with LK bridging gaps, or LK-tracked from the first frame);
3. each depth frame is sampled at those pixels (``depth_sampling``: nearest surface cluster or median
   of a window);
4-5. :func:`perception.pipeline.fuse_window` fuses them (the paper's array rules on the samples that
   pass the 2-D consistency check, or every frame deprojected and fused in 3-D by ``kalman``) into
   world points at the last frame; this is the same function the harvest episode runs;
6. errors are taken against the ground truth at the last frame, and against the window's mean.

The keypoints scored ("with ground truth") are those of every shoot whose ground-truth visibility
is > 0 at the detection frame; one that was not detected, was lost by the tracker or got no valid
depth has error NaN: a miss, which PCK counts as a failure and OKS as 0 (docs/metrics.md).

:func:`observe_window` does steps 1-3 once; :func:`slice_observation` takes the last n frames of an
observation (recomputing the consistency check on them) so that ``teasim sweep`` compares every
(rule, N, T) on identical frames; :func:`estimate` and :func:`evaluate` do steps 4-6.
Shapes: S shoots of the scene (ground-truth order), K = 8 keypoints, N frames.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from perception.detector import Detection, Detector, GroundTruth, OracleConfig, OracleDetector
from perception.keypoints import NUM_KEYPOINTS
from perception.metrics3d import DEFAULT_OKS_K, keypoint_errors_mm, oks, shoot_scale_mm
from perception.pipeline import (
    CameraModel,
    FusedKeypoints,
    LocalizeConfig,
    LocalizeError,
    check_frames,
    frame_keypoints,
    fuse_window,
    sample_frames,
)
from perception.recording import Recording
from perception.rs_temporal import RsTemporalFilter, rs_temporal_sample
from perception.tracking import TrackResult, consistency_mask, mean_keypoint_distance

DETECTORS: tuple[str, ...] = ("oracle", "ecs-tea")  # names `make_detector` builds
MATCH_GATE_PX = 20.0  # farthest mean keypoint distance at which a detection is taken for a ground-truth shoot


def make_detector(name: str = "oracle", *, pixel_noise_px: float = 1.0, miss_rate: float = 0.0,
                  seed: int = 0, weights: str | Path | None = None, truth: GroundTruth | None = None,
                  refiner: str | Path | None = None, reference_depth_m: float = 0.0,
                  refine_full_res: bool = True) -> Detector:
    """A detector by name (``DETECTORS``): ``oracle`` = ground truth (the ``truth`` stream, or the frames'
    ground_truth.json entries) + Gaussian pixel noise and misses; ``ecs-tea`` = the trained model of
    ``weights`` (default: the shipped assets/weights/ecs-tea.pt), which never sees ground truth, with the optional
    second stage ``refiner`` (pick-refiner weights, perception.refiner) re-placing its pick point and stem nodes, and
    ``reference_depth_m`` (EcsTeaDetector: frames of nearer targets shrunk to that distance's scale)."""
    if refiner is not None and name != "ecs-tea":
        raise LocalizeError("refiner", str(refiner), f"refines the ECS-Tea detector's keypoints, not {name!r}'s")
    if name == "oracle":
        return OracleDetector(OracleConfig(pixel_noise_px=pixel_noise_px, miss_rate=miss_rate, seed=seed),
                              truth=truth)
    if name == "ecs-tea":
        from perception.ecs_tea_detector import DEFAULT_WEIGHTS, EcsTeaDetector

        path = Path(weights) if weights is not None else DEFAULT_WEIGHTS
        if not path.is_file():
            raise LocalizeError("weights", str(path), "no such file: ECS-Tea needs trained weights")
        return EcsTeaDetector(path, refiner=refiner, reference_depth_m=reference_depth_m,
                              refine_full_res=refine_full_res)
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
    """Detections, per-frame keypoint pixels and depth samples (S, 8, N) of one window, before fusion."""

    window: Window
    keypoints0_px: np.ndarray  # (S, 8, 2) detections at the first frame, NaN = not detected
    has_truth: np.ndarray  # (S, 8) scored keypoints: visibility > 0 at the detection frame
    tracks: TrackResult  # uv_px (S, 8, N, 2), valid and consistent (S, 8, N)
    raw_samples_m: np.ndarray  # (S, 8, N) depth at the pixels (LocalizeConfig.depth_sampling), NaN = none
    samples_m: np.ndarray  # (S, 8, N) raw samples with the 2-D-consistency-rejected frames set NaN

    @property
    def rejected(self) -> np.ndarray:
        """(S, 8, N) tracked frames the consistency check rejected."""
        return self.tracks.valid & ~self.tracks.consistent

    @property
    def times_s(self) -> np.ndarray:
        """(N,) simulated time of each frame."""
        return np.array([float(e.get("t", i)) for i, e in enumerate(self.window.entries)])


def scored_keypoints(window: Window, depth_range_m: tuple[float, float] | None = None) -> np.ndarray:
    """(S, 8) keypoints scored: visibility > 0 at the window's first frame (and true depth in the range)."""
    scored = window.visibility[0] > 0
    if depth_range_m is not None:
        T = window.T_world_camera[0]
        z = (window.keypoints_world[0] - T[:3, 3]) @ T[:3, 2]
        scored &= (z >= depth_range_m[0]) & (z <= depth_range_m[1])
    return scored


def observe_window(recording: Recording, end: int, n_frames: int, detector: Detector,
                   config: LocalizeConfig = LocalizeConfig(), camera: CameraModel | None = None) -> Observation:
    """Detect at the window's first frame, follow the keypoints through its N frames, sample depth at them.

    Keypoints are scored if visible at the detection frame and, with ``config.depth_range_m``, if
    their true depth there lies in that range (e.g. the 0.3-0.6 m working distance).
    """
    camera = camera or CameraModel.from_json(recording.camera)
    window = load_window(recording, end, n_frames)
    detections = detector.detect(window.rgb[0], window.entries[0])
    kp0 = match_detections(detections, window.shoot_ids, window.keypoints_px[0])
    tracks = frame_keypoints(window.rgb, kp0, config, lambda t: detector.detect(window.rgb[t], window.entries[t]))
    raw = sample_frames(window.depth_z16, tracks.uv_px, camera, config)
    raw = np.where(tracks.valid, raw, np.nan)
    return Observation(window, kp0, scored_keypoints(window, config.depth_range_m), tracks, raw,
                       np.where(tracks.consistent, raw, np.nan))


def slice_observation(obs: Observation, n_frames: int, config: LocalizeConfig = LocalizeConfig()) -> Observation:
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
    tr = config.tracker
    consistent = consistency_mask(uv, valid, tr.epsilon_px, tr.jitter_k, tr.jitter_min_px)
    raw = obs.raw_samples_m[..., cut]
    return Observation(window, obs.keypoints0_px, obs.has_truth, TrackResult(uv, valid, consistent), raw,
                       np.where(consistent, raw, np.nan))


def estimate(obs: Observation, config: LocalizeConfig, camera: CameraModel,
             rs_filter: RsTemporalFilter | None = None) -> FusedKeypoints:
    """Fuse an observation by ``config.rule`` (:func:`perception.pipeline.fuse_window`).

    ``rs-temporal`` needs ``rs_filter`` (one per camera size, reset here per window); it filters the
    window's depth frames and samples the last output at the last tracked pixel.
    """
    rs_depth = None
    if config.rule == "rs-temporal":
        if rs_filter is None:
            raise LocalizeError("rs_filter", None, "rule 'rs-temporal' needs an RsTemporalFilter for the recording")
        rs_depth = rs_temporal_sample(obs.window.depth_z16, obs.tracks.uv_px[..., -1, :], rs_filter,
                                      config.sample_window_px)
    return fuse_window(obs.tracks.uv_px, obs.tracks.consistent, obs.raw_samples_m, obs.window.T_world_camera,
                       obs.times_s, camera, config, rs_depth)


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
    obs = observe_window(recording, end, config.frames, detector, config, camera)
    own_filter = rs_filter is None and config.rule == "rs-temporal"
    if own_filter:
        rs_filter = RsTemporalFilter(camera.intrinsics, camera.rs_temporal_config(config.rs_temporal))
    try:
        fused = estimate(obs, config, camera, rs_filter)
    finally:
        if own_filter and rs_filter is not None:
            rs_filter.close()
    return evaluate(obs, fused.world)

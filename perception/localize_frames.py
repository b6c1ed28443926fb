"""The one localization pipeline over windows of RGBDFrames from any source (simulator, recording, bag,
camera): detect at a window's first frame, keypoints in every frame, depth, fuse (perception.pipeline).
Ground truth is optional and used only to score (`score_against_truth`)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from perception.detector import Detection, Detector
from perception.frames import RGBDFrame
from perception.keypoints import NUM_KEYPOINTS, PICK_INDEX
from perception.metrics3d import keypoint_errors_mm, oks, shoot_scale_mm
from perception.pipeline import CameraModel, FusedKeypoints, LocalizeConfig, frame_keypoints, fuse_window, sample_frames


@dataclass(frozen=True, eq=False)
class FrameWindowResult:
    """The shoots found in one window of N frames, fused at its last frame."""

    t_s: float  # the last frame's time
    detections: list[Detection]  # at the first frame
    fused: FusedKeypoints  # (S, 8) world points (camera frame where the source has no pose)
    T_world_camera: np.ndarray | None  # (4, 4) of the last frame, None where the source has no pose

    def camera_points(self) -> np.ndarray:
        """(S, 8, 3) fused points in the last frame's camera frame."""
        if self.T_world_camera is None:
            return self.fused.world
        T = np.linalg.inv(self.T_world_camera)
        return self.fused.world @ T[:3, :3].T + T[:3, 3]


def camera_model(frames: Sequence[RGBDFrame], camera: dict | None = None) -> CameraModel:
    """The localization camera of a window: from a camera.json when known, else the frames' intrinsics and
    depth unit, the frame rate from their time stamps and the D435 stereo defaults."""
    if camera is not None:
        return CameraModel.from_json(camera)
    dt = np.diff([f.t_s for f in frames])
    fps = 1.0 / float(np.median(dt)) if dt.size and np.median(dt) > 0 else CameraModel.fps
    return CameraModel(frames[-1].intrinsics, frames[-1].depth_units_m, fps=fps)


def localize_window(frames: Sequence[RGBDFrame], detector: Detector, config: LocalizeConfig = LocalizeConfig(),
                    camera: CameraModel | None = None) -> FrameWindowResult:
    """Localize every shoot detected at frames[0] over the window (frames' meta is the detector's context)."""
    if not frames:
        raise ValueError("a window needs at least one frame")
    camera = camera or camera_model(frames)
    rgb = [f.rgb for f in frames]
    ctx = [f.meta for f in frames]
    posed = all(f.T_world_camera is not None for f in frames)
    T = np.stack([np.asarray(f.T_world_camera, float) if posed else np.eye(4) for f in frames])  # (N, 4, 4)
    detections = detector.detect(rgb[0], ctx[0])
    kp0 = (np.stack([d.keypoints_px for d in detections]) if detections
           else np.zeros((0, NUM_KEYPOINTS, 2)))  # (S, 8, 2)
    tracks = frame_keypoints(rgb, kp0, config, lambda t: detector.detect(rgb[t], ctx[t]))
    raw = sample_frames(np.stack([f.depth for f in frames]), tracks.uv_px, camera, config)  # (S, 8, N)
    raw = np.where(tracks.valid, raw, np.nan)
    fused = fuse_window(tracks.uv_px, tracks.consistent, raw, T, np.array([f.t_s for f in frames]), camera, config)
    return FrameWindowResult(frames[-1].t_s, detections, fused, T[-1] if posed else None)


def windows(frames: Iterable[RGBDFrame], n_frames: int, max_windows: int | None = None) -> Iterator[list[RGBDFrame]]:
    """Consecutive non-overlapping windows of n_frames (a shorter tail is dropped)."""
    buf: list[RGBDFrame] = []
    count = 0
    for f in frames:
        buf.append(f)
        if len(buf) == n_frames:
            yield buf
            buf, count = [], count + 1
            if max_windows is not None and count >= max_windows:
                return


def score_against_truth(result: FrameWindowResult, truth_world_m: np.ndarray, match_m: float = 0.03) -> dict:
    """Errors of a window's shoots against the true keypoints (G, 8, 3) at its last frame: each fused shoot
    is matched to the true shoot whose pick point is nearest (within match_m), unmatched ones are misses."""
    est = result.fused.world  # (S, 8, 3)
    rows: list[dict[str, object] | None] = []
    for s in range(est.shape[0]):
        d = np.linalg.norm(truth_world_m[:, PICK_INDEX] - est[s, PICK_INDEX], axis=1) if len(truth_world_m) else []
        g = int(np.nanargmin(d)) if len(d) and np.isfinite(d).any() else -1
        if g < 0 or not d[g] <= match_m:
            rows.append(None)
            continue
        err = keypoint_errors_mm(est[s] * 1000, truth_world_m[g] * 1000)
        rows.append({"truth_index": g, "errors_mm": err,
                     "oks": float(oks(err, shoot_scale_mm(truth_world_m[g] * 1000)))})
    return {"matches": rows}

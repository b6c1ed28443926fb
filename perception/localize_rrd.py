"""localize.rrd: a rerun recording of `teasim localize`, one time point per window (timeline `t_s`).

    camera            Transform3D (pose, when the source has one) + Pinhole, at each window's last frame
    camera/rgb        EncodedImage; camera/depth EncodedDepthImage
    camera/detections Points2D + camera/boxes Boxes2D: the detections at the window's first frame
    camera/fused      Points3D: the fused keypoints in the camera frame (entity under the camera: rerun
                      places them with the camera's pose)
    camera/truth      Points3D: ground truth in the camera frame (simulator sources only)
    metrics/pick_error_mm  Scalars: per matched shoot (simulator sources only)

The entity layout follows perception/rrd.py, which `teasim episode` uses for its camera too.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr

from perception.frames import RGBDFrame
from perception.localize_frames import FrameWindowResult
from perception.rrd import (
    annotation_context,
    log_camera_frame,
    log_detections,
    log_keypoints_3d,
    open_recording,
)


class LocalizeRecorder:
    """Writes localize.rrd beside its final name and renames it into place on close()."""

    def __init__(self, path: Path, recording_id: str = "teasim-localize") -> None:
        self.path = Path(path)
        self._partial = self.path.with_name(f".{self.path.name}.partial")
        self.rec = open_recording(self._partial, recording_id)
        self.rec.log("camera", annotation_context(), static=True)

    def window(self, frame: RGBDFrame, result: FrameWindowResult, truth_camera_m: np.ndarray | None = None,
               pick_errors_mm: list[float] | None = None) -> None:
        """One window: its last frame, the first frame's detections, fused (and true) keypoints."""
        self.rec.set_time("t_s", duration=float(result.t_s))
        log_camera_frame(self.rec, "camera", frame.rgb, frame.depth, frame.intrinsics, frame.depth_units_m,
                         result.T_world_camera)
        log_detections(self.rec, "camera", result.detections)
        log_keypoints_3d(self.rec, "camera/fused", result.camera_points())
        if truth_camera_m is not None:
            log_keypoints_3d(self.rec, "camera/truth", truth_camera_m, color=(60, 220, 60))
        for err in pick_errors_mm or ():
            if np.isfinite(err):
                self.rec.log("metrics/pick_error_mm", rr.Scalars(float(err)))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
        os.replace(self._partial, self.path)

    def discard(self) -> None:
        """Drop the partial file (an interrupted or failed run)."""
        self.rec.disconnect()
        Path(self._partial).unlink(missing_ok=True)

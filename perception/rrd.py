"""rerun logging of what a camera sees and what perception makes of it, shared by every .rrd teasim writes.

`teasim episode` (harvest/recorder.py) and `teasim localize` (perception/localize_rrd.py) both log a camera
frame, its detections and fused keypoints through these functions, so the two recordings read alike:

    {camera}                 Transform3D (pose, when known) + Pinhole (K, RDF optical frame)
    {camera}/rgb             EncodedImage (JPEG)
    {camera}/depth           EncodedDepthImage (PNG16, meter = 1 / depth unit)
    {camera}/detections      Points2D with keypoint ids under the AnnotationContext (skeleton)
    {camera}/boxes           Boxes2D of the detections, labelled with their scores

rerun 0.41: no log_time column (deterministic files); `rr.Scalars`, not `rr.Scalar`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import rerun as rr

from perception.deproject import Intrinsics
from perception.detector import Detection
from perception.keypoints import KEYPOINT_NAMES, SKELETON

SHOOT_CLASS = 1


def annotation_context() -> rr.AnnotationContext:
    """One class 'shoot' with the 8 named keypoints and the skeleton."""
    return rr.AnnotationContext([rr.ClassDescription(
        info=rr.AnnotationInfo(id=SHOOT_CLASS, label="shoot", color=(60, 200, 60)),
        keypoint_annotations=[rr.AnnotationInfo(id=i, label=n) for i, n in enumerate(KEYPOINT_NAMES)],
        keypoint_connections=list(SKELETON))])


def open_recording(partial: Path, recording_id: str) -> rr.RecordingStream:
    """A recording stream saving to `partial` (renamed into place by the caller when complete), no log time."""
    rec = rr.RecordingStream("teasim", recording_id=recording_id)
    rec.set_log_time_enabled(False)
    rec.save(str(partial))
    return rec


def log_camera_frame(rec: rr.RecordingStream, entity: str, rgb: np.ndarray, depth_z16: np.ndarray,
                     intr: Intrinsics, depth_units_m: float = 0.001, T_world_camera: np.ndarray | None = None,
                     jpeg_quality: int = 90) -> None:
    """Pose (if known), pinhole, JPEG colour and PNG16 depth of one frame under `entity`."""
    if T_world_camera is not None:
        T = np.asarray(T_world_camera, float)
        rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
    K = np.array([[intr.fx, 0, intr.ppx], [0, intr.fy, intr.ppy], [0, 0, 1.0]])
    rec.log(entity, rr.Pinhole(image_from_camera=K, resolution=[intr.width, intr.height],
                               camera_xyz=rr.ViewCoordinates.RDF))
    _, jpg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    rec.log(f"{entity}/rgb", rr.EncodedImage(contents=jpg.tobytes(), media_type="image/jpeg"))
    _, png = cv2.imencode(".png", depth_z16)
    rec.log(f"{entity}/depth", rr.EncodedDepthImage(png.tobytes(), media_type="image/png",
                                                   meter=1.0 / depth_units_m))


def log_detections(rec: rr.RecordingStream, entity: str, dets: Sequence[Detection]) -> None:
    """The detections' keypoints (skeleton via the annotation context) and boxes under `entity`."""
    if not dets:
        return
    kps = np.concatenate([d.keypoints_px for d in dets])
    ids = np.tile(np.arange(len(KEYPOINT_NAMES)), len(dets))
    keep = np.isfinite(kps).all(axis=1)
    rec.log(f"{entity}/detections", rr.Points2D(kps[keep], keypoint_ids=ids[keep], class_ids=SHOOT_CLASS, radii=2.0))
    rec.log(f"{entity}/boxes", rr.Boxes2D(array=np.array([d.bbox_px for d in dets]), array_format=rr.Box2DFormat.XYXY,
                                          labels=[f"{d.score:.2f}" for d in dets]))


def log_keypoints_3d(rec: rr.RecordingStream, entity: str, points: np.ndarray,
                     color: tuple[int, int, int] = (40, 120, 250)) -> None:
    """Keypoints (S, 8, 3) or (8, 3) as Points3D with keypoint ids; non-finite ones left out."""
    pts = np.asarray(points, float).reshape(-1, len(KEYPOINT_NAMES), 3)
    ids = np.tile(np.arange(len(KEYPOINT_NAMES)), len(pts))
    flat = pts.reshape(-1, 3)
    ok = np.isfinite(flat).all(axis=1)
    rec.log(entity, rr.Points3D(flat[ok], keypoint_ids=ids[ok], class_ids=SHOOT_CLASS, radii=0.002, colors=color))

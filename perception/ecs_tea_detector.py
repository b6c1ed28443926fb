"""`EcsTeaDetector`: the trained ECS-Tea (or baseline) pose model behind the `Detector` interface.

    detector = EcsTeaDetector("assets/weights/ecs-tea.pt")
    detections = detector.detect(rgb)          # list[Detection], keypoints NaN where conf < kpt_conf
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import assets
from perception.detector import Detection, Detector, DetectorError

if TYPE_CHECKING:
    from perception.train.predict import Prediction

DEFAULT_WEIGHTS = assets.path("weights/ecs-tea.pt")  # installed with the package (wheel or editable)
# its second stage (perception.refiner), found the same way; here so that naming it never imports torch
DEFAULT_REFINER_WEIGHTS = assets.path("weights/pick-refiner.pt")


class EcsTeaDetector(Detector):
    """Shoots and keypoints from a pose model: score >= conf after NMS; keypoints with confidence >= kpt_conf."""

    def __init__(self, weights: str | Path = DEFAULT_WEIGHTS, conf: float = 0.25, iou: float = 0.7,
                 kpt_conf: float = 0.5, imgsz: int | None = None, device: str = "cpu",
                 refiner: str | Path | None = None, reference_depth_m: float = 0.0,
                 refine_full_res: bool = True) -> None:
        """Load the weights (imgsz defaults to the training size stored in the file); `refiner`: the weights of the
        optional second stage that re-places the pick point from a full-resolution crop (perception.refiner).
        `reference_depth_m` > 0: a frame whose context says its target is nearer (``target_depth_m``) is shrunk by
        target_depth_m / reference_depth_m into a grey canvas of its own size before detection, so that the model sees
        the shoot at the size it sees it from reference_depth_m; `refine_full_res`: the second stage then runs on the
        original frame (else on the canvas)."""
        from perception.train.predict import Predictor

        if not 0.0 <= kpt_conf <= 1.0:
            raise DetectorError("kpt_conf", kpt_conf, "must be in [0, 1]")
        if not Path(weights).is_file():
            raise DetectorError("weights", str(weights), "no such file")
        if refiner is not None and not Path(refiner).is_file():
            raise DetectorError("refiner", str(refiner), "no such file")
        if not 0.0 <= reference_depth_m <= 10.0:
            raise DetectorError("reference_depth_m", reference_depth_m, "must be in [0, 10] m (0: off)")
        self.predictor = Predictor(weights, imgsz, conf, iou, device, refiner=refiner)
        self.kpt_conf = kpt_conf
        self.reference_depth_m = reference_depth_m
        self.refine_full_res = refine_full_res

    def _scale(self, context: Mapping[str, Any] | None) -> float:
        """The shrink factor of a frame: target depth / reference depth where the target is nearer, else 1."""
        depth = None if context is None else context.get("target_depth_m")
        if not self.reference_depth_m or depth is None or not np.isfinite(depth) or depth <= 0:
            return 1.0
        return min(1.0, float(depth) / self.reference_depth_m)

    def _predict_shrunk(self, rgb: np.ndarray, scale: float) -> Prediction:
        """The prediction on `rgb` shrunk by `scale` into a grey (114) canvas of its size, in `rgb`'s pixels."""
        import cv2

        H, W = rgb.shape[:2]
        w, h = max(1, round(W * scale)), max(1, round(H * scale))
        ox, oy = (W - w) // 2, (H - h) // 2
        canvas = np.full_like(rgb, 114)
        canvas[oy:oy + h, ox:ox + w] = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
        pred = self.predictor(canvas, refine=not self.refine_full_res)
        sx, sy = W / w, H / h  # canvas pixel centre u -> original (u - ox + 0.5) * sx - 0.5
        kp = pred.keypoints.copy()
        kp[..., 0] = (kp[..., 0] - ox + 0.5) * sx - 0.5
        kp[..., 1] = (kp[..., 1] - oy + 0.5) * sy - 0.5
        boxes = pred.boxes.copy()
        boxes[:, [0, 2]] = (boxes[:, [0, 2]] - ox) * sx
        boxes[:, [1, 3]] = (boxes[:, [1, 3]] - oy) * sy
        if self.refine_full_res and self.predictor.refiner is not None and len(kp):
            kp = self.predictor.refiner.refine(rgb, kp).astype(kp.dtype)
        pred.keypoints, pred.boxes = kp, boxes
        return pred

    def detect(self, rgb: np.ndarray | None, context: Mapping[str, Any] | None = None) -> list[Detection]:
        """Detect shoots in an (H, W, 3) uint8 RGB frame; `context` may hold the target's expected depth
        (``target_depth_m``, used with reference_depth_m)."""
        if rgb is None:
            raise DetectorError("rgb", None, "the ECS-Tea detector needs the image")
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise DetectorError("rgb", f"{rgb.dtype} {rgb.shape}", "must be an (H, W, 3) uint8 RGB image")
        scale = self._scale(context)
        pred = self.predictor(rgb) if scale >= 1.0 else self._predict_shrunk(rgb, scale)
        out = []
        for box, score, kp in zip(pred.boxes, pred.scores, pred.keypoints):
            found = kp[:, 2] >= self.kpt_conf
            out.append(Detection(keypoints_px=np.where(found[:, None], kp[:, :2], np.nan),
                                 keypoint_conf=np.where(found, kp[:, 2], 0.0), bbox_px=box, score=float(score)))
        return out

"""`EcsTeaDetector`: the trained ECS-Tea (or baseline) pose model behind the `Detector` interface.

    detector = EcsTeaDetector("assets/weights/ecs-tea.pt")
    detections = detector.detect(rgb)          # list[Detection], keypoints NaN where conf < kpt_conf
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

import assets
from perception.detector import Detection, Detector, DetectorError

DEFAULT_WEIGHTS = assets.path("weights/ecs-tea.pt")  # installed with the package (wheel or editable)
# its second stage (perception.refiner), found the same way; here so that naming it never imports torch
DEFAULT_REFINER_WEIGHTS = assets.path("weights/pick-refiner.pt")


class EcsTeaDetector(Detector):
    """Shoots and keypoints from a pose model: score >= conf after NMS; keypoints with confidence >= kpt_conf."""

    def __init__(self, weights: str | Path = DEFAULT_WEIGHTS, conf: float = 0.25, iou: float = 0.7,
                 kpt_conf: float = 0.5, imgsz: int | None = None, device: str = "cpu",
                 refiner: str | Path | None = None) -> None:
        """Load the weights (imgsz defaults to the training size stored in the file); `refiner`: the weights of the
        optional second stage that re-places the pick point from a full-resolution crop (perception.refiner)."""
        from perception.train.predict import Predictor

        if not 0.0 <= kpt_conf <= 1.0:
            raise DetectorError("kpt_conf", kpt_conf, "must be in [0, 1]")
        if not Path(weights).is_file():
            raise DetectorError("weights", str(weights), "no such file")
        if refiner is not None and not Path(refiner).is_file():
            raise DetectorError("refiner", str(refiner), "no such file")
        self.predictor = Predictor(weights, imgsz, conf, iou, device, refiner=refiner)
        self.kpt_conf = kpt_conf

    def detect(self, rgb: np.ndarray | None, context: Mapping[str, Any] | None = None) -> list[Detection]:
        """Detect shoots in an (H, W, 3) uint8 RGB frame; `context` is ignored."""
        if rgb is None:
            raise DetectorError("rgb", None, "the ECS-Tea detector needs the image")
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise DetectorError("rgb", f"{rgb.dtype} {rgb.shape}", "must be an (H, W, 3) uint8 RGB image")
        pred = self.predictor(rgb)
        out = []
        for box, score, kp in zip(pred.boxes, pred.scores, pred.keypoints):
            found = kp[:, 2] >= self.kpt_conf
            out.append(Detection(keypoints_px=np.where(found[:, None], kp[:, :2], np.nan),
                                 keypoint_conf=np.where(found, kp[:, 2], 0.0), bbox_px=box, score=float(score)))
        return out

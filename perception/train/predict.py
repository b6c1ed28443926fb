"""Inference: prepare (resize + letterbox), forward, decode, NMS, map back; keypoints with confidences.

    pred = Predictor("assets/weights/ecs-tea.pt")(rgb)    # Prediction in original pixels
    cv2.imwrite("out.png", draw_prediction(rgb, pred)[..., ::-1])
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from perception.keypoints import NUM_KEYPOINTS
from perception.model import Letterbox, non_max_suppression
from perception.refiner import PickRefiner
from perception.train.dataset import prepare_image, to_tensor
from perception.train.weights import load_model


@dataclass
class Prediction:
    """Detections of one image in original pixels: boxes (n, 4) xyxy, scores (n,), keypoints (n, 8, 3) x y conf."""

    boxes: np.ndarray
    scores: np.ndarray
    keypoints: np.ndarray

    def __len__(self) -> int:
        return len(self.scores)


def to_original(det: torch.Tensor, lb: Letterbox) -> np.ndarray:
    """NMS rows (n, 6 + 3K) in input pixels -> the same rows with boxes and keypoints in original pixels."""
    out = det.detach().float().cpu().numpy().copy()
    if len(out):
        out[:, :4] = lb.boxes_to_original(out[:, :4])
        k = out[:, 6:].reshape(-1, NUM_KEYPOINTS, 3)
        out[:, 6:] = lb.points_to_original(k).reshape(len(out), -1)
    return out


def postprocess(pred: torch.Tensor, lbs: list[Letterbox], conf: float, iou: float, max_det: int = 300) -> list[np.ndarray]:
    """Decoded model output (bs, A, 4 + 1 + 3K) -> per image NMS rows in original pixels."""
    dets = non_max_suppression(pred, nc=1, conf_thres=conf, iou_thres=iou, max_det=max_det)
    return [to_original(d, lb) for d, lb in zip(dets, lbs)]


def as_prediction(rows: np.ndarray) -> Prediction:
    """NMS rows -> Prediction."""
    return Prediction(rows[:, :4], rows[:, 4], rows[:, 6:].reshape(-1, NUM_KEYPOINTS, 3))


class Predictor:
    """A loaded, fused model and its post-processing settings."""

    def __init__(self, weights: str | Path, imgsz: int | None = None, conf: float = 0.25, iou: float = 0.7,
                 device: str = "cpu", max_det: int = 300, refiner: PickRefiner | str | Path | None = None) -> None:
        """Load weights (imgsz defaults to the training size stored in the file). `refiner` (a PickRefiner or its
        weights file) re-places the pick point and its stem neighbours from a full-resolution crop of each
        detection (the optional second stage, perception.refiner)."""
        self.model, trained, self.info = load_model(weights)
        self.refiner = refiner if refiner is None or isinstance(refiner, PickRefiner) else PickRefiner.load(refiner)
        self.device = torch.device(device)
        self.model.to(self.device)
        self.imgsz = imgsz or trained
        self.conf, self.iou, self.max_det = conf, iou, max_det

    @torch.no_grad()
    def predict(self, images: list[np.ndarray], refine: bool = True) -> list[Prediction]:
        """Predictions for RGB uint8 images (each prepared on its own, then batched by shape); `refine` False skips
        the second stage (a caller that refines on other pixels)."""
        out = []
        for rgb in images:
            img, lb = prepare_image(rgb, self.imgsz)
            pred = self.model(to_tensor([img]).to(self.device))
            p = as_prediction(postprocess(pred, [lb], self.conf, self.iou, self.max_det)[0])
            if refine and self.refiner is not None and len(p):
                p.keypoints = self.refiner.refine(rgb, p.keypoints).astype(p.keypoints.dtype)
            out.append(p)
        return out

    def __call__(self, rgb: np.ndarray, refine: bool = True) -> Prediction:
        return self.predict([rgb], refine)[0]


def draw_prediction(rgb: np.ndarray, pred: Prediction, kpt_thres: float = 0.5) -> np.ndarray:
    """A copy of the RGB image with boxes, scores, skeletons and keypoints (conf >= kpt_thres) drawn."""
    from perception.data.preview import BOX_COLOUR, draw_instances
    from perception.data.sample import Instance, Sample

    instances = tuple(Instance(np.maximum(box, np.r_[box[:2], box[:2]]), kp[:, :2], np.where(kp[:, 2] >= kpt_thres, 2, 0))
                      for box, kp in zip(pred.boxes, pred.keypoints))
    out = draw_instances(Sample(np.ascontiguousarray(rgb), instances), radius_px=2)
    for box, score in zip(pred.boxes, pred.scores):
        cv2.putText(out, f"{score:.2f}", (int(box[0]), max(int(box[1]) - 3, 8)), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    BOX_COLOUR, 1)
    return out

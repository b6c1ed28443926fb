"""EcsTeaDetector's shrink for near targets: the model sees the frame shrunk by target depth / reference depth in a
grey canvas of the frame's size, and its keypoints come back in the frame's pixels."""

from __future__ import annotations

import numpy as np
import pytest

from perception.detector import DetectorError
from perception.ecs_tea_detector import DEFAULT_WEIGHTS, EcsTeaDetector
from perception.train.predict import Prediction


class BrightSpot:
    """A stand-in model: one 'shoot' whose 8 keypoints sit at the intensity-weighted centre of the white pixels of
    the image it is given (no refiner); it records the images it saw."""

    refiner = None

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def __call__(self, rgb: np.ndarray, refine: bool = True) -> Prediction:
        self.seen.append(rgb)
        w = (rgb[..., 0].astype(float) > 200) * rgb[..., 0].astype(float)
        ys, xs = np.indices(w.shape)
        x, y = (w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()
        kp = np.tile([x, y, 0.9], (1, 8, 1))
        return Prediction(np.array([[x - 5, y - 5, x + 5, y + 5]]), np.array([0.8]), kp)


def _detector(reference_m: float) -> tuple[EcsTeaDetector, BrightSpot]:
    det = EcsTeaDetector(DEFAULT_WEIGHTS, reference_depth_m=reference_m)
    det.predictor = fake = BrightSpot()
    return det, fake


def test_a_near_target_is_detected_shrunk_and_mapped_back_to_the_frame() -> None:
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[100:104, 500:504] = 255  # a 4 x 4 px spot centred at (501.5, 101.5)
    det, fake = _detector(0.35)
    (d,) = det.detect(rgb, {"target_depth_m": 0.21})
    seen = fake.seen[-1]
    assert seen.shape == rgb.shape
    # shrunk by 0.21 / 0.35 = 0.6 into the middle of a grey canvas: 384 x 288 at (128, 96)
    assert (seen[:96] == 114).all() and (seen[:, :128] == 114).all() and (seen[96 + 288:] == 114).all()
    # the spot's centre in the canvas is 128 + (501.5 + 0.5) * 0.6 - 0.5 = 428.7, 96 + 102 * 0.6 - 0.5 = 156.7
    u = (seen[..., 0] > 200).nonzero()
    assert abs(u[1].mean() - 428.7) < 0.6 and abs(u[0].mean() - 156.7) < 0.6
    assert np.allclose(d.keypoints_px[:, 0], 501.5, atol=0.8) and np.allclose(d.keypoints_px[:, 1], 101.5, atol=0.8)
    assert np.allclose(d.bbox_px, [501.5 - 5 / 0.6, 101.5 - 5 / 0.6, 501.5 + 5 / 0.6, 101.5 + 5 / 0.6], atol=0.8)


def test_frames_of_far_or_unknown_targets_are_not_shrunk() -> None:
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[200:202, 300:302] = 255
    for reference, context in ((0.35, {"target_depth_m": 0.5}), (0.35, {}), (0.35, None), (0.0, {"target_depth_m": 0.1})):
        det, fake = _detector(reference)
        (d,) = det.detect(rgb, context)
        assert fake.seen[-1] is rgb
        assert np.allclose(d.keypoints_px[:, :2], [300.5, 200.5])
    with pytest.raises(DetectorError, match="reference_depth_m"):
        EcsTeaDetector(DEFAULT_WEIGHTS, reference_depth_m=-1.0)

"""Shoot keypoint detectors: the ``Detector`` interface and an oracle built from ground truth.

``OracleDetector`` stands in for a trained ECS-Tea model: it reads one frame entry of
ground_truth.json (docs/recording-format.md) and returns the shoots a perfect-but-noisy detector
would see, so that tracking, fusion and metrics can be studied apart from detection quality.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from perception.checks import Checked, fraction, integer, non_negative, spec
from perception.errors import ConfigError
from perception.keypoints import NUM_KEYPOINTS, VIS_PARTLY_OCCLUDED, VIS_VISIBLE

# Keypoint confidence the oracle reports per COCO visibility flag (0 -> not detected).
ORACLE_CONF = {VIS_VISIBLE: 1.0, VIS_PARTLY_OCCLUDED: 0.5}


class DetectorError(ConfigError):
    """A detector setting, image or ground-truth entry holds a bad value."""


@dataclass(frozen=True, eq=False)
class Detection:
    """One detected shoot: 8 keypoints (NaN = not found), their confidences, a box, a score and an id."""

    keypoints_px: np.ndarray  # (8, 2) (u, v), pixel centres are integers
    keypoint_conf: np.ndarray  # (8,) in [0, 1], 0 where the keypoint is NaN
    bbox_px: np.ndarray  # (4,) x_min, y_min, x_max, y_max
    score: float
    shoot_id: int | None = None  # ground-truth id for the oracle, None for a real detector

    def __post_init__(self) -> None:
        """Check the array shapes."""
        for field, shape in (("keypoints_px", (NUM_KEYPOINTS, 2)), ("keypoint_conf", (NUM_KEYPOINTS,)),
                             ("bbox_px", (4,))):
            value = np.asarray(getattr(self, field), dtype=float)
            if value.shape != shape:
                raise DetectorError(field, f"shape {value.shape}", f"must have shape {shape}")
            object.__setattr__(self, field, value)


class Detector(ABC):
    """Anything that finds shoots and their 8 keypoints in an RGB frame."""

    @abstractmethod
    def detect(self, rgb: np.ndarray | None, context: Mapping[str, Any] | None = None) -> list[Detection]:
        """Return the shoots found in ``rgb`` (H, W, 3); ``context`` carries per-frame extras (index, truth)."""


@dataclass(frozen=True)
class OracleConfig(Checked):
    """Noise and misses of the oracle detector."""

    ERROR = DetectorError
    pixel_noise_px: float = spec(1.0, non_negative("px"), "std of the Gaussian added to each keypoint coordinate")
    miss_rate: float = spec(0.0, fraction(), "probability that a detectable shoot is missed as a whole")
    seed: int = spec(0, integer(0), "noise seed")


def _shoot_array(shoot: Mapping[str, Any], field: str, shape: tuple[int, ...]) -> np.ndarray:
    """Read ``field`` of a ground-truth shoot dict as a float array of ``shape``."""
    if field not in shoot:
        raise DetectorError(field, None, f"missing from ground-truth shoot {shoot.get('id')!r}")
    value = np.asarray(shoot[field], dtype=float)
    if value.shape != shape:
        raise DetectorError(field, f"shape {value.shape}", f"must have shape {shape} (shoot {shoot.get('id')!r})")
    return value


GroundTruth = Callable[[Mapping[str, Any]], Sequence[Mapping[str, Any]]]  # frame context -> its true shoots


class OracleDetector(Detector):
    """Ground-truth keypoints plus Gaussian pixel noise and random misses, honouring visibility."""

    def __init__(self, config: OracleConfig = OracleConfig(), image_size_px: tuple[int, int] | None = None,
                 truth: GroundTruth | None = None) -> None:
        """``image_size_px`` = (width, height) is used when ``detect`` gets no image. ``truth`` is the ground-truth
        stream, given at construction: it maps a frame's context to that frame's ground-truth shoots
        (ground_truth.json entries). Without it the context itself must carry them as "shoots" (a recording's
        frames with their ground_truth.json entry as meta)."""
        self.config = config
        self.image_size_px = image_size_px
        self.truth = truth

    def _size(self, rgb: np.ndarray | None) -> tuple[int, int]:
        """Image (width, height) from the frame, else from the constructor."""
        if rgb is not None:
            rgb = np.asarray(rgb)
            if rgb.ndim not in (2, 3):
                raise DetectorError("rgb", f"shape {rgb.shape}", "must be an (H, W) or (H, W, 3) image")
            return rgb.shape[1], rgb.shape[0]
        if self.image_size_px is None:
            raise DetectorError("rgb", None, "pass the frame or build the oracle with image_size_px=(W, H)")
        return self.image_size_px

    def detect(self, rgb: np.ndarray | None, context: Mapping[str, Any] | None = None) -> list[Detection]:
        """Detect the true shoots of the frame ``context`` describes (its "index" seeds the noise): from the
        ground-truth stream given at construction, else from the context's own "shoots"."""
        if context is None or "index" not in context:
            raise DetectorError("context", None if context is None else sorted(context),
                                "the oracle needs the frame's context with its 'index'")
        if self.truth is not None:
            shoots = self.truth(context)
        elif "shoots" in context:
            shoots = context["shoots"]
        else:
            raise DetectorError("truth", None, "the oracle needs ground truth: build it with truth=... or give "
                                               "frames whose context holds their ground_truth.json 'shoots'")
        width, height = self._size(rgb)
        return [d for d in (self._detect_shoot(s, int(context["index"]), width, height)
                            for s in shoots) if d is not None]

    def _detect_shoot(self, shoot: Mapping[str, Any], frame_index: int, width: int,
                      height: int) -> Detection | None:
        """Noisy detection of one ground-truth shoot, or None if it is invisible, outside or missed."""
        uv = _shoot_array(shoot, "keypoints_px", (NUM_KEYPOINTS, 2))
        vis = _shoot_array(shoot, "visibility", (NUM_KEYPOINTS,))
        shoot_id = int(shoot["id"]) if shoot.get("id") is not None else None
        # One generator per (seed, frame, shoot): results do not depend on call order or on other shoots.
        rng = np.random.default_rng([self.config.seed, frame_index, 0 if shoot_id is None else shoot_id + 1])
        missed = rng.random() < self.config.miss_rate
        noise = rng.normal(0.0, 1.0, size=(NUM_KEYPOINTS, 2)) * self.config.pixel_noise_px
        inside = ((uv[:, 0] >= -0.5) & (uv[:, 0] < width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < height - 0.5))
        seen = inside & (vis > 0)
        if missed or not seen.any():
            return None
        keypoints = np.where(seen[:, None], uv + noise, np.nan)
        conf = np.where(seen, [ORACLE_CONF.get(int(v), 0.0) for v in vis], 0.0)
        box = shoot.get("bbox_px")
        if box is None:
            found = keypoints[seen]
            box = [*found.min(axis=0), *found.max(axis=0)]
        return Detection(keypoints_px=keypoints, keypoint_conf=conf, bbox_px=np.asarray(box, float), score=1.0,
                         shoot_id=shoot_id)

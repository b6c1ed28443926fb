"""The in-memory labelled image that every dataset tool takes and returns."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from perception.data.errors import DatasetError
from perception.keypoints import NUM_KEYPOINTS

VISIBILITY_VALUES = (0, 1, 2)


def _frozen_array(value: object, shape: tuple[int, ...], dtype: type, what: str) -> np.ndarray:
    """A read-only copy of `value` with the given shape, or DatasetError naming `what`."""
    try:
        array: np.ndarray = np.array(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{what}={value!r}: not numeric ({exc})") from None
    if array.shape != shape:
        raise DatasetError(f"{what} has shape {array.shape}, expected {shape}")
    if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        raise DatasetError(f"{what}={array.tolist()!r}: holds NaN or infinity")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Instance:
    """One tea shoot: box [x_min, y_min, x_max, y_max], 8 keypoints (u, v) and COCO visibility, in pixels.

    Coordinates follow docs/recording-format.md: integer values are pixel centres.
    `area_px` is the shoot's segmentation area when known (COCO `area`); None means use the box area.
    """

    bbox_xyxy: np.ndarray
    keypoints: np.ndarray
    visibility: np.ndarray
    area_px: float | None = None

    def __post_init__(self) -> None:
        """Copy the arrays read-only and check shapes, finiteness and visibility values."""
        object.__setattr__(self, "bbox_xyxy", _frozen_array(self.bbox_xyxy, (4,), np.float64, "bbox_xyxy"))
        object.__setattr__(
            self, "keypoints", _frozen_array(self.keypoints, (NUM_KEYPOINTS, 2), np.float64, "keypoints")
        )
        vis = _frozen_array(self.visibility, (NUM_KEYPOINTS,), np.float64, "visibility")
        if not np.all(np.isin(vis, VISIBILITY_VALUES)):
            raise DatasetError(f"visibility={vis.tolist()!r}: every value must be 0, 1 or 2")
        vis = vis.astype(np.int64)
        vis.setflags(write=False)
        object.__setattr__(self, "visibility", vis)
        x0, y0, x1, y1 = self.bbox_xyxy
        if x1 < x0 or y1 < y0:
            raise DatasetError(f"bbox_xyxy={self.bbox_xyxy.tolist()!r}: x_max < x_min or y_max < y_min")
        if self.area_px is not None and not (np.isfinite(self.area_px) and self.area_px >= 0):
            raise DatasetError(f"area_px={self.area_px!r}: must be a finite non-negative number or None")


@dataclass(frozen=True, eq=False)
class Sample:
    """An RGB image (H x W x 3 uint8), the shoots labelled in it and the file name it is stored under."""

    image: np.ndarray
    instances: tuple[Instance, ...] = field(default_factory=tuple)
    file_name: str = "image"

    def __post_init__(self) -> None:
        """Check the image layout and that every instance is an Instance."""
        image = self.image
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            desc = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
            raise DatasetError(f"Sample {self.file_name!r}: image must be H x W x 3 uint8 RGB, got {desc}")
        if image.shape[0] == 0 or image.shape[1] == 0:
            raise DatasetError(f"Sample {self.file_name!r}: image is empty, shape {image.shape}")
        instances = tuple(self.instances)
        for i, inst in enumerate(instances):
            if not isinstance(inst, Instance):
                raise DatasetError(f"Sample {self.file_name!r}: instance {i} is {type(inst).__name__}, not Instance")
        object.__setattr__(self, "instances", instances)

    @property
    def width(self) -> int:
        """Image width in pixels."""
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        """Image height in pixels."""
        return int(self.image.shape[0])

"""The frame vocabulary every source speaks: an aligned RGB-D frame with its camera model and optional pose,
and the `FrameSource` protocol (the live simulator, a recording folder, a ROS 2 bag, a RealSense camera)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from perception.deproject import Intrinsics


@dataclass(frozen=True, eq=False)
class RGBDFrame:
    """One colour image with its aligned depth, in the colour camera's frame."""

    t_s: float  # capture time, seconds (source clock)
    rgb: np.ndarray  # (H, W, 3) uint8, RGB order
    depth: np.ndarray  # (H, W) uint16 z16, depth_units_m per unit, 0 = no depth
    intrinsics: Intrinsics  # of the colour stream the depth is aligned to
    depth_units_m: float = 0.001
    T_world_camera: np.ndarray | None = None  # (4, 4) camera pose in the world (optical frame), if known
    meta: dict = field(default_factory=dict)  # source-specific extras (e.g. the recording's frame index)

    def __post_init__(self) -> None:
        h, w = self.intrinsics.height, self.intrinsics.width
        if self.rgb.shape != (h, w, 3) or self.rgb.dtype != np.uint8:
            raise ValueError(f"rgb is {self.rgb.shape} {self.rgb.dtype}, expected ({h}, {w}, 3) uint8")
        if self.depth.shape != (h, w) or self.depth.dtype != np.uint16:
            raise ValueError(f"depth is {self.depth.shape} {self.depth.dtype}, expected ({h}, {w}) uint16")
        if self.T_world_camera is not None and np.asarray(self.T_world_camera).shape != (4, 4):
            raise ValueError("T_world_camera must be a 4x4 matrix")


@runtime_checkable
class FrameSource(Protocol):
    """Anything that yields RGBDFrames in time order."""

    def __iter__(self) -> Iterator[RGBDFrame]: ...

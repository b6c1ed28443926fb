"""Reading a `teasim scene` recording folder (docs/recording-format.md): camera.json, ground_truth.json,
rgb/ and depth/ PNGs. Pure file reading, no simulator: perception runs on recordings without MuJoCo."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from perception.data.image_io import ImageReadError, read_image
from perception.errors import RecordingError
from perception.keypoints import KEYPOINT_NAMES


@dataclass
class Recording:
    """Read access to a recording folder."""

    root: Path
    camera: dict
    ground_truth: dict

    @classmethod
    def open(cls, root: str | Path) -> Recording:
        """Open and validate a recording folder."""
        root = Path(root)
        for name in ("camera.json", "ground_truth.json"):
            if not (root / name).is_file():
                raise RecordingError(f"{root}: missing {name} (not a teasim recording?)")
        try:
            camera = json.loads((root / "camera.json").read_text())
            gt = json.loads((root / "ground_truth.json").read_text())
        except json.JSONDecodeError as exc:
            raise RecordingError(f"{root}: malformed JSON: {exc}") from None
        if gt.get("keypoint_names") != list(KEYPOINT_NAMES):
            raise RecordingError(f"{root}: keypoint_names differ from {list(KEYPOINT_NAMES)}")
        return cls(root, camera, gt)

    @property
    def frames(self) -> list[dict]:
        return self.ground_truth["frames"]

    def __len__(self) -> int:
        return len(self.frames)

    def rgb(self, k: int) -> np.ndarray:
        """Frame k's RGB (H, W, 3) uint8."""
        img = self._read(f"rgb/{k:06d}.png", cv2.IMREAD_COLOR)
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def depth_z16(self, k: int) -> np.ndarray:
        """Frame k's depth (H, W) uint16 in depth units."""
        img = self._read(f"depth/{k:06d}.png", cv2.IMREAD_UNCHANGED)
        if img.dtype != np.uint16 or img.ndim != 2:
            raise RecordingError(f"{self.root}: depth/{k:06d}.png is not a single-channel uint16 image")
        return img

    def _read(self, name: str, flags: int) -> np.ndarray:
        """One image of the recording, refused unless it has the camera's size (camera.json)."""
        w, h = int(self.camera["width"]), int(self.camera["height"])
        try:
            img = read_image(self.root / name, flags, max_pixels=w * h)
        except ImageReadError as exc:
            raise RecordingError(f"{self.root}: {name}: {str(exc).split(': ', 1)[-1]}") from None
        if img.shape[:2] != (h, w):
            raise RecordingError(f"{self.root}: {name} is {img.shape[1]}x{img.shape[0]} but camera.json says {w}x{h}")
        return img

    def iter_frames(self) -> Iterator[tuple[dict, np.ndarray, np.ndarray]]:
        """(ground-truth entry, rgb, depth) for every frame in order."""
        for k, entry in enumerate(self.frames):
            yield entry, self.rgb(k), self.depth_z16(k)

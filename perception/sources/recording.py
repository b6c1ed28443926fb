"""A `teasim scene` recording folder as a FrameSource."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from perception.deproject import Intrinsics
from perception.frames import RGBDFrame
from perception.recording import Recording


class RecordingSource:
    """Frames of a recording folder in order, with the camera pose of each; with `with_truth` each frame's
    meta is its ground_truth.json entry (for scoring and the oracle detector), else just its index."""

    def __init__(self, root: str | Path, with_truth: bool = False) -> None:
        self.with_truth = with_truth
        self.recording = Recording.open(root)
        self.intrinsics = Intrinsics.from_json(self.recording.camera)
        self.depth_units_m = float(self.recording.camera.get("depth_scale", 0.001))

    def __len__(self) -> int:
        return len(self.recording)

    def __iter__(self) -> Iterator[RGBDFrame]:
        for k, (entry, rgb, depth) in enumerate(self.recording.iter_frames()):
            meta = {**entry, "index": k} if self.with_truth else {"index": k}
            yield RGBDFrame(float(entry["t"]), rgb, depth, self.intrinsics, self.depth_units_m,
                            np.asarray(entry["T_world_camera"], float), meta)

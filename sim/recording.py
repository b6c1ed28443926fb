"""Write and read recording folders (layout in docs/recording-format.md).

A recording is written into a temporary sibling folder and renamed into place at the end, so an
interrupted run never leaves a half-written recording under the requested name.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from perception.data.atomic import dir_mode, swap_in, write_bytes_atomic
from perception.data.image_io import ImageReadError, read_image
from sim.errors import ConfigError, RecordingError
from sim.keypoints import KEYPOINT_NAMES, SKELETON
from sim.scene import Frame, Scene

FORMAT_VERSION = 1


def write_json_atomic(path: Path, data: object) -> None:
    """Write JSON to path atomically (perception.data.atomic.write_bytes_atomic)."""
    write_bytes_atomic(path, json.dumps(data, indent=1).encode())


def frame_entry(index: int, frame: Frame) -> dict:
    """The ground_truth.json entry of one frame."""
    return {"index": index, "t": round(frame.t, 6), "T_world_camera": np.round(frame.T_world_camera, 7).tolist(),
            "shoots": frame.truth.to_json() if frame.truth is not None else []}


def write_frame_images(folder: Path, index: int, frame: Frame) -> None:
    """rgb/NNNNNN.png and depth/NNNNNN.png (uint16)."""
    cv2.imwrite(str(folder / "rgb" / f"{index:06d}.png"), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(folder / "depth" / f"{index:06d}.png"), frame.depth_z16)


def prepare_output(out: Path, overwrite: bool) -> Path:
    """Check the destination and return a fresh temporary folder beside it."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise ConfigError("--out", str(out), "exists and is not empty (pass --overwrite to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.partial-"))
    os.chmod(tmp, dir_mode())  # what the folder will be once renamed into place
    (tmp / "rgb").mkdir()
    (tmp / "depth").mkdir()
    return tmp


def commit_output(tmp: Path, out: Path) -> None:
    """Move a finished temporary folder into place (replacing an old one only now)."""
    swap_in(tmp, out)


def record(scene: Scene, out: Path, seconds: float, fps: float, overwrite: bool = False,
           progress: Callable[[int, int], None] | None = None, save_model: bool = True) -> Path:
    """Simulate `seconds` and record the wrist camera at `fps` of simulated time into `out`.

    Frame k is taken at the physics step nearest k/fps, so the mean rate is exactly fps even when
    1/fps is not a whole number of timesteps (90 fps at dt = 2 ms alternates 5- and 6-step gaps).
    `save_model=False` skips scene.xml and its textures (faster, for throw-away recordings).
    """
    if not seconds > 0:
        raise ConfigError("--seconds", seconds, "must be > 0")
    if not fps > 0:
        raise ConfigError("--fps", fps, "must be > 0")
    dt = scene.model.opt.timestep
    if fps * dt > 1.0 + 1e-9:
        raise ConfigError("--fps", fps, f"must be at most the physics rate {1 / dt:.0f} Hz")
    n_frames = int(round(seconds * fps))
    frame_step = [int(round(k / (fps * dt))) for k in range(n_frames)]
    tmp = prepare_output(out, overwrite)
    try:
        frames = []
        for k in range(n_frames):
            if k:
                scene.step(frame_step[k] - frame_step[k - 1])
            frame = scene.capture()
            write_frame_images(tmp, k, frame)
            frames.append(frame_entry(k, frame))
            if progress:
                progress(k + 1, n_frames)
        cam = scene.intrinsics.to_json(scene.config.camera)
        cam["fps"] = float(fps)
        write_json_atomic(tmp / "camera.json", cam)
        write_json_atomic(tmp / "ground_truth.json", {
            "format_version": FORMAT_VERSION, "keypoint_names": list(KEYPOINT_NAMES),
            "skeleton": [list(p) for p in SKELETON], "seed": scene.config.seed,
            "episode_seed": scene.episode_seed, "config": scene.config.to_dict(), "frames": frames})
        if save_model:
            scene.save_xml(tmp / "scene.xml")
        commit_output(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return Path(out)


@dataclass
class Recording:
    """Read access to a recording folder."""

    root: Path
    camera: dict
    ground_truth: dict

    @classmethod
    def open(cls, root: str | Path) -> "Recording":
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

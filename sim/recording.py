"""Write and read recording folders (layout in docs/recording-format.md).

A recording is written into a temporary sibling folder and renamed into place at the end, so an
interrupted run never leaves a half-written recording under the requested name.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import cv2

from perception.data.atomic import partial_dir, swap_in, write_bytes_atomic
from perception.recording import Recording  # noqa: F401  (the reader; re-exported)
from sim.errors import ConfigError
from sim.frame_source import SimulatorSource, truth_entry
from sim.keypoints import KEYPOINT_NAMES, SKELETON
from sim.scene import Frame, Scene

FORMAT_VERSION = 1


def write_json_atomic(path: Path, data: object) -> None:
    """Write JSON to path atomically (perception.data.atomic.write_bytes_atomic)."""
    write_bytes_atomic(path, json.dumps(data, indent=1).encode())


def write_frame_images(folder: Path, index: int, frame: Frame) -> None:
    """rgb/NNNNNN.png and depth/NNNNNN.png (uint16)."""
    cv2.imwrite(str(folder / "rgb" / f"{index:06d}.png"), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(folder / "depth" / f"{index:06d}.png"), frame.depth_z16)


def prepare_output(out: Path, overwrite: bool) -> Path:
    """Check the destination and return a fresh temporary folder beside it."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise ConfigError("--out", str(out), "exists and is not empty (pass --overwrite to replace it)")
    tmp = partial_dir(out)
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
    source = SimulatorSource(scene, seconds, fps, with_truth=True)  # the frame schedule and its checks
    tmp = prepare_output(out, overwrite)
    try:
        frames = []
        for k, frame in source.frames():
            write_frame_images(tmp, k, frame)
            frames.append(truth_entry(k, frame))
            if progress:
                progress(k + 1, len(source))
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



"""The live simulator as a perception FrameSource: the wrist camera at a fixed rate of simulated time.

`SimulatorSource(scene, seconds, fps)` steps the scene's physics (wind included) between frames and yields
each capture as a `perception.frames.RGBDFrame` with the camera pose. Ground truth is a separate, optional
stream: with `with_truth` each frame's meta also holds its ground_truth.json entry (docs/recording-format.md),
which only the scorer and the oracle detector read. A recording written by `sim.recording.record` from the
same scene state holds the very same frames (tests/test_frame_sources.py).
"""

from __future__ import annotations

from collections.abc import Iterator

from perception.frames import RGBDFrame
from sim.errors import ConfigError
from sim.scene import Frame, Scene


def frame_schedule(seconds: float, fps: float, timestep_s: float) -> list[int]:
    """The physics step of each frame: frame k at the step nearest k / fps, so the mean rate is exactly fps
    even when 1/fps is not a whole number of time steps (90 fps at dt = 2 ms alternates 5- and 6-step gaps)."""
    if not seconds > 0:
        raise ConfigError("--seconds", seconds, "must be > 0")
    if not fps > 0:
        raise ConfigError("--fps", fps, "must be > 0")
    if fps * timestep_s > 1.0 + 1e-9:
        raise ConfigError("--fps", fps, f"must be at most the physics rate {1 / timestep_s:.0f} Hz")
    return [round(k / (fps * timestep_s)) for k in range(round(seconds * fps))]


def truth_entry(index: int, frame: Frame) -> dict:
    """The ground_truth.json entry of one frame (the pose at full precision: a rounded rotation is no longer
    orthonormal)."""
    return {"index": index, "t": round(frame.t, 6), "T_world_camera": frame.T_world_camera.tolist(),
            "shoots": frame.truth.to_json() if frame.truth is not None else []}


class SimulatorSource:
    """Frames of the running simulator, `seconds` long at `fps` of simulated time (one pass)."""

    def __init__(self, scene: Scene, seconds: float, fps: float, with_truth: bool = False) -> None:
        self.scene = scene
        self.fps = float(fps)
        self.with_truth = with_truth
        self.steps = frame_schedule(seconds, fps, scene.model.opt.timestep)
        self.depth_units_m = float(scene.config.camera.depth_units_m)

    @property
    def camera_json(self) -> dict:
        """The camera.json of this stream (intrinsics, depth scale, stereo parameters, rate)."""
        return {**self.scene.intrinsics.to_json(self.scene.config.camera), "fps": self.fps}

    def __len__(self) -> int:
        return len(self.steps)

    def frames(self) -> Iterator[tuple[int, Frame]]:
        """(index, the simulator's own Frame) at each scheduled step."""
        for k, step in enumerate(self.steps):
            if k:
                self.scene.step(step - self.steps[k - 1])
            yield k, self.scene.capture(ground_truth=self.with_truth)

    def __iter__(self) -> Iterator[RGBDFrame]:
        for k, frame in self.frames():
            meta = {**truth_entry(k, frame), "index": k} if self.with_truth else {"index": k}
            yield RGBDFrame(float(frame.t), frame.rgb, frame.depth_z16, self.scene.intrinsics, self.depth_units_m,
                            frame.T_world_camera, meta)

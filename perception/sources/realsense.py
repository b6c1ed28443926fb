"""A RealSense camera (D435i) or an SDK recording (.db3) as a FrameSource, through pyrealsense2.

Depth is aligned to colour by the SDK (`rs.align`), the intrinsics are the colour stream profile's and the
depth unit is the depth sensor's. No camera pose: give one to the frames' consumer, or use a bag with /tf.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from perception.deproject import Intrinsics
from perception.errors import ConfigError, RecordingError
from perception.frames import RGBDFrame

RS_MODELS = {"none": "none", "brown_conrady": "brown_conrady", "inverse_brown_conrady": "inverse_brown_conrady",
             "kannala_brandt4": "kannala_brandt4"}


def intrinsics_from_rs(ri) -> Intrinsics:
    """perception Intrinsics of an rs2_intrinsics."""
    model = str(ri.model).split(".")[-1]
    if model not in RS_MODELS:
        raise RecordingError(f"the camera reports distortion model {model!r}, which deprojection does not support")
    return Intrinsics(int(ri.width), int(ri.height), float(ri.fx), float(ri.fy), float(ri.ppx), float(ri.ppy),
                      RS_MODELS[model], tuple(float(c) for c in ri.coeffs))


class RealSenseSource:
    """Aligned RGB-D frames from a live camera (`serial`, or the first one) or from an SDK recording
    (`playback`, played as fast as it decodes); `max_frames` stops a live stream."""

    def __init__(self, serial: str | None = None, *, playback: str | Path | None = None, width: int = 640,
                 height: int = 480, fps: int = 30, max_frames: int | None = None, align: bool = True,
                 timeout_ms: int = 5000) -> None:
        if playback is not None and not Path(playback).is_file():
            raise ConfigError("playback", str(playback), "no such SDK recording")
        if max_frames is not None and max_frames < 1:
            raise ConfigError("max_frames", max_frames, "must be an integer >= 1")
        self.serial, self.playback = serial, None if playback is None else Path(playback)
        self.size, self.fps, self.max_frames, self.align, self.timeout_ms = (width, height), fps, max_frames, align, \
            timeout_ms

    def __iter__(self) -> Iterator[RGBDFrame]:
        import pyrealsense2 as rs

        pipe, cfg = rs.pipeline(), rs.config()
        if self.playback is not None:
            cfg.enable_device_from_file(str(self.playback), repeat_playback=False)
        else:
            if self.serial:
                cfg.enable_device(self.serial)
            w, h = self.size
            cfg.enable_stream(rs.stream.depth, w, h, rs.format.z16, self.fps)
            cfg.enable_stream(rs.stream.color, w, h, rs.format.rgb8, self.fps)
        try:
            if self.playback is not None:
                # Non-real-time and paused before the pipeline starts (the resolved device is the one it plays):
                # set after start, the first frames played in real time and were lost (2 of 4), and a sensor
                # started before the other played alone (15 of 200 lost, 1 run in 15); non-real-time, the
                # pipeline waits for a slow consumer instead of dropping frames.
                played = cfg.resolve(rs.pipeline_wrapper(pipe)).get_device().as_playback()
                played.set_real_time(False)
                played.pause()
            profile = pipe.start(cfg)
            if self.playback is not None:
                profile.get_device().as_playback().resume()
        except RuntimeError as exc:
            raise RecordingError(f"RealSense: {exc}") from None
        try:
            intr = intrinsics_from_rs(profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics())
            units = float(profile.get_device().first_depth_sensor().get_depth_scale())
            align = rs.align(rs.stream.color) if self.align else None
            played = profile.get_device().as_playback() if self.playback is not None else None
            n = waited_ms = 0
            while self.max_frames is None or n < self.max_frames:
                ok, fs = pipe.try_wait_for_frames(self.timeout_ms if played is None else 100)
                if not ok:
                    waited_ms += self.timeout_ms if played is None else 100
                    if played is None or waited_ms >= self.timeout_ms or \
                            played.current_status() == rs.playback_status.stopped:
                        break  # the end of a recording (or a camera that stopped sending)
                    continue
                waited_ms = 0
                fs = align.process(fs) if align is not None else fs
                color, depth = fs.get_color_frame(), fs.get_depth_frame()
                if not color or not depth:
                    continue
                rgb = np.asanyarray(color.get_data()).copy()
                if str(color.get_profile().format()).endswith("bgr8"):
                    rgb = np.ascontiguousarray(rgb[..., ::-1])
                yield RGBDFrame(color.get_timestamp() / 1000.0, rgb, np.asanyarray(depth.get_data()).copy(), intr,
                                units, None, {"frame_number": int(color.get_frame_number())})
                n += 1
        finally:
            pipe.stop()

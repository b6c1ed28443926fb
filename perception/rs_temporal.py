"""The RealSense SDK temporal filter as the vendor baseline for multi-frame keypoint depth.

Synthetic z16 frames are pushed through a pyrealsense2 ``software_device`` and the chain
depth -> disparity -> temporal(alpha, delta, persistence) -> depth, as Intel recommends
(shared depth-camera notes, sections 5 and 8.2). Two traps are handled here:

* the disparity transform silently passes frames through unless the software sensor has *both*
  read-only options ``depth_units`` and ``stereo_baseline``: both are set, and every frame is
  checked to have become ``disparity32``;
* run on z16 the temporal filter truncates (a -1 mm to -5 mm bias); in the disparity domain it is
  unbiased, so ``delta_32nd_px`` is in the disparity frame's raw units, 1/32 px (20 = 0.625 px).

The filter is an EMA (IIR) with history per pixel; keep one instance per stream and call
:meth:`RsTemporalFilter.reset` between independent windows.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from perception import d435
from perception.checks import Checked, Maybe, Number, fraction, integer, positive, spec
from perception.deproject import Intrinsics
from perception.depth_sampling import sample_depth
from perception.errors import ConfigError, TeasimError


class RsTemporalError(TeasimError):
    """The SDK chain misbehaved (e.g. the disparity transform passed a frame through) or a frame is malformed."""


class RsTemporalConfigError(ConfigError):
    """A temporal-filter setting holds a value outside the SDK's range."""


@dataclass(frozen=True)
class RsTemporalConfig(Checked):
    """SDK temporal-filter settings (defaults are the SDK's) and the software sensor's depth parameters.

    The ranges are those pyrealsense2 2.59 accepts."""

    ERROR = RsTemporalConfigError
    alpha: float = spec(0.4, fraction(), "filter_smooth_alpha")
    delta_32nd_px: float = spec(20.0, Number(1.0, 100.0), "filter_smooth_delta, in disparity steps of 1/32 px")
    persistence: int = spec(3, integer(0, 8), "holes_fill: 0 off, 1 valid 8/8, 2 two of last 3, 3 two of last 4, "
                                              "... 8 always")
    depth_units_m: float = spec(d435.DEPTH_UNITS_M, positive("m"), "metres per depth unit")
    baseline_mm: float = spec(d435.BASELINE_M * 1000.0, positive("mm"), "stereo baseline")
    fps: int = spec(d435.FPS, integer(1, 1000), "frame rate")
    # Focal length the disparity transform uses: the depth imager's (camera.json depth_focal_px), since a
    # D435 filters before aligning to colour. None = the frames' own fx. It sets what delta means in depth.
    disparity_focal_px: float | None = spec(None, Maybe(positive("px")), "focal length of the disparity transform")


class RsTemporalFilter:
    """One z16 depth stream through software_device -> disparity -> SDK temporal filter -> depth."""

    def __init__(self, intrinsics: Intrinsics, config: RsTemporalConfig = RsTemporalConfig()) -> None:
        """Build the software depth-stereo sensor for frames of ``intrinsics``' size and start it."""
        import pyrealsense2 as rs

        self._rs = rs
        self.intrinsics = intrinsics
        self.config = config
        self._device = rs.software_device()
        self._sensor = self._device.add_sensor("Stereo Module")
        stream = rs.video_stream()
        stream.type, stream.fmt, stream.index, stream.uid = rs.stream.depth, rs.format.z16, 0, 0
        stream.width, stream.height, stream.fps, stream.bpp = intrinsics.width, intrinsics.height, config.fps, 2
        f = config.disparity_focal_px
        stream.intrinsics = (intrinsics if f is None else replace(intrinsics, fx=f, fy=f)).to_rs()
        self._profile = self._sensor.add_video_stream(stream)
        # Both read-only options make it a depth-stereo sensor; without them to-disparity is a no-op.
        self._sensor.add_read_only_option(rs.option.depth_units, config.depth_units_m)
        self._sensor.add_read_only_option(rs.option.stereo_baseline, config.baseline_mm)
        self._queue = rs.frame_queue(2, keep_frames=True)
        self._sensor.open(self._profile)
        self._sensor.start(self._queue)
        self._to_disparity = rs.disparity_transform(True)
        self._to_depth = rs.disparity_transform(False)
        self._frame_number = 0
        self._open = True
        self.reset()

    def reset(self) -> None:
        """Forget the filter's per-pixel history (a fresh SDK temporal filter with the configured options)."""
        rs = self._rs
        self._temporal = rs.temporal_filter()
        self._temporal.set_option(rs.option.filter_smooth_alpha, float(self.config.alpha))
        self._temporal.set_option(rs.option.filter_smooth_delta, float(self.config.delta_32nd_px))
        self._temporal.set_option(rs.option.holes_fill, float(self.config.persistence))

    def _inject(self, z16: np.ndarray) -> Any:
        """Push one z16 frame into the software sensor and return it as an SDK depth frame."""
        rs = self._rs
        frame = rs.software_video_frame()
        frame.pixels = z16
        frame.bpp, frame.stride = 2, 2 * self.intrinsics.width
        frame.timestamp = self._frame_number * 1000.0 / self.config.fps
        frame.domain = rs.timestamp_domain.hardware_clock
        frame.frame_number = self._frame_number
        frame.depth_units = self.config.depth_units_m
        frame.profile = self._profile.as_video_stream_profile()
        self._frame_number += 1
        self._sensor.on_video_frame(frame)
        return self._queue.wait_for_frame(5000).as_depth_frame()

    def process(self, z16: np.ndarray) -> np.ndarray:
        """Filter one (H, W) uint16 z16 frame, continuing the history, and return the filtered z16 frame."""
        if not self._open:
            raise RsTemporalError("the filter was closed; build a new RsTemporalFilter")
        z16 = np.asarray(z16)
        shape = (self.intrinsics.height, self.intrinsics.width)
        if z16.dtype != np.uint16 or z16.shape != shape:  # the binding would misread any other dtype
            raise RsTemporalError(f"z16 frame must be uint16 of shape {shape}, got {z16.dtype} {z16.shape}")
        depth = self._inject(np.ascontiguousarray(z16))
        disparity = self._to_disparity.process(depth)
        if disparity.get_profile().format() != self._rs.format.disparity32:
            raise RsTemporalError("disparity transform passed the frame through: the software sensor is not "
                                  "a depth-stereo sensor (needs depth_units and stereo_baseline)")
        out = self._to_depth.process(self._temporal.process(disparity))
        return np.asanyarray(out.get_data()).copy()

    def process_window(self, frames_z16: np.ndarray) -> np.ndarray:
        """Reset, filter the N frames (N, H, W) in order and return the filtered last frame (H, W)."""
        frames = np.asarray(frames_z16)
        if frames.ndim != 3 or frames.shape[0] < 1:
            raise RsTemporalError(f"a window needs frames of shape (N, H, W), N >= 1, got {frames.shape}")
        self.reset()
        for frame in frames:
            out = self.process(frame)
        return out

    def close(self) -> None:
        """Stop and close the software sensor."""
        if self._open:
            self._sensor.stop()
            self._sensor.close()
            self._open = False

    def __enter__(self) -> RsTemporalFilter:
        """Use as a context manager that closes the sensor on exit."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the sensor."""
        self.close()


def rs_temporal_sample(frames_z16: np.ndarray, uv_px: np.ndarray, rs_filter: RsTemporalFilter,
                       window_px: int = 1) -> np.ndarray:
    """Filter an N-frame window with the SDK chain and sample the filtered last frame at pixels (..., 2), metres."""
    last = rs_filter.process_window(frames_z16)
    return sample_depth(last, uv_px, rs_filter.config.depth_units_m, window_px)

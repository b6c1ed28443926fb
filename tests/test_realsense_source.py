"""The RealSense source plays an SDK recording made from a software device: the frames pushed in come out,
with the SDK's intrinsics and depth unit (no camera needed)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from perception.sources.realsense import RealSenseSource

W, H, FPS = 64, 48, 30


def _record(path, frames, rs):
    dev = rs.software_device()
    depth_s, color_s = dev.add_sensor("Stereo Module"), dev.add_sensor("RGB Camera")
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = W, H, 61.5, 61.0, 31.2, 23.7
    intr.model, intr.coeffs = rs.distortion.inverse_brown_conrady, [0.0] * 5

    def stream(kind, fmt, bpp, uid):
        s = rs.video_stream()
        s.type, s.fmt, s.index, s.uid, s.width, s.height, s.fps, s.bpp, s.intrinsics = kind, fmt, 0, uid, W, H, FPS, bpp, intr
        return s

    dp = depth_s.add_video_stream(stream(rs.stream.depth, rs.format.z16, 2, 0))
    cp = color_s.add_video_stream(stream(rs.stream.color, rs.format.rgb8, 3, 1))
    depth_s.add_read_only_option(rs.option.depth_units, 0.001)
    depth_s.add_read_only_option(rs.option.stereo_baseline, 50.0)
    ext = rs.extrinsics()
    ext.rotation, ext.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0]
    dp.register_extrinsics_to(cp, ext)
    rec = rs.recorder(str(path), dev)
    sensors = rec.query_sensors()
    queue = rs.frame_queue(16, keep_frames=True)
    for s, p in zip(sensors, (dp, cp)):
        s.open(p)
        s.start(queue)
    for k, (depth, rgb) in enumerate(frames):
        for sensor, prof, img, bpp in ((depth_s, dp, depth, 2), (color_s, cp, rgb, 3)):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = np.ascontiguousarray(img), bpp, W * bpp
            f.timestamp, f.domain, f.frame_number = k * 1000.0 / FPS, rs.timestamp_domain.hardware_clock, k
            f.profile = prof.as_video_stream_profile()
            if bpp == 2:
                f.depth_units = 0.001
            sensor.on_video_frame(f)
        time.sleep(0.05)
    for s in sensors:
        s.stop()
        s.close()
    del rec, sensors


def test_sdk_recording_plays_back_through_the_source(tmp_path):
    rs = pytest.importorskip("pyrealsense2")
    yy, xx = np.mgrid[0:H, 0:W]
    rng = np.random.default_rng(3)
    frames = [((500 + 2 * xx + yy + 7 * k).astype(np.uint16), rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
              for k in range(4)]
    _record(tmp_path / "cam.db3", frames, rs)
    got = list(RealSenseSource(playback=tmp_path / "cam.db3", align=False))
    # The SDK's recorder may drop a frame on a loaded machine; every frame that comes out is the one pushed.
    assert len(got) >= len(frames) - 1 and len({f.meta["frame_number"] for f in got}) == len(got)
    for f in got:
        depth, rgb = frames[f.meta["frame_number"]]
        np.testing.assert_array_equal(f.rgb, rgb)
        np.testing.assert_array_equal(f.depth, depth)
        assert (f.intrinsics.width, f.intrinsics.fx, f.intrinsics.ppy, f.intrinsics.model) == (W, 61.5, pytest.approx(23.7),
                                                                                                "inverse_brown_conrady")
        assert f.depth_units_m == pytest.approx(0.001)
    aligned = list(RealSenseSource(playback=tmp_path / "cam.db3"))  # the SDK's align, identity extrinsics
    for f in aligned:
        depth, _ = frames[f.meta["frame_number"]]
        assert np.mean(f.depth == depth) > 0.95


def test_a_missing_recording_is_named(tmp_path):
    from perception.errors import ConfigError

    with pytest.raises(ConfigError, match="nope.db3"):
        RealSenseSource(playback=tmp_path / "nope.db3")

"""The RealSense source plays an SDK recording made from a software device: the frames pushed in come out,
with the SDK's intrinsics and depth unit (no camera needed)."""

from __future__ import annotations

import sqlite3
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


def _recorded(path) -> int:
    """Depth images in an SDK recording, read from its SQLite tables (independent of the SDK)."""
    with sqlite3.connect(path) as con:
        return con.execute("SELECT COUNT(*) FROM messages m JOIN topics t ON m.topic_id = t.id "
                           "WHERE t.name LIKE '%Depth%/image/data%'").fetchone()[0]


def test_sdk_recording_plays_back_through_the_source(tmp_path):
    rs = pytest.importorskip("pyrealsense2")
    yy, xx = np.mgrid[0:H, 0:W]
    rng = np.random.default_rng(3)
    frames = [((500 + 2 * xx + yy + 7 * k).astype(np.uint16), rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
              for k in range(4)]
    _record(tmp_path / "cam.db3", frames, rs)
    got = list(RealSenseSource(playback=tmp_path / "cam.db3", align=False))
    # Every frame the recorder wrote (counted in the bag itself) comes out, once, in order.
    numbers = [f.meta["frame_number"] for f in got]
    assert numbers == sorted(set(numbers)) and len(numbers) == _recorded(tmp_path / "cam.db3")
    assert len(got) >= len(frames) - 1  # the SDK's recorder may drop a frame on a loaded machine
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


def test_a_long_recording_loses_no_frame_to_a_slow_consumer(tmp_path, monkeypatch):
    """The SDK's pipeline started recordings in real time and dropped the first frames (2 of 4 measured); the
    source plays them paused until both sensors listen, non-real-time, so a slow consumer gets every frame."""
    rs = pytest.importorskip("pyrealsense2")
    monkeypatch.setattr(time, "sleep", lambda s: None)  # record as fast as the SDK takes frames
    frames = [(np.full((H, W), 400 + k, np.uint16), np.full((H, W, 3), k % 256, np.uint8)) for k in range(200)]
    _record(tmp_path / "long.db3", frames, rs)
    monkeypatch.undo()
    got = []
    for f in RealSenseSource(playback=tmp_path / "long.db3", align=False):
        got.append((f.meta["frame_number"], int(f.depth[0, 0])))
        time.sleep(0.01)
    assert [k for k, _ in got] == sorted({k for k, _ in got}) and all(d == 400 + k for k, d in got)
    assert len(got) == _recorded(tmp_path / "long.db3")
    assert len(got) >= 190

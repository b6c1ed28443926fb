"""Image reads check the header's pixel count before decoding, and recordings check the camera's size."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from perception.data.image_io import ImageReadError, image_size, read_image


@pytest.mark.parametrize("ext", [".png", ".jpg"])
@pytest.mark.parametrize("w, h", [(1, 1), (640, 480), (37, 1201)])
def test_header_size_matches_the_decoded_image(tmp_path, ext, w, h):
    img = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(ext, img)
    assert ok
    assert image_size(buf.tobytes()) == (w, h)
    (tmp_path / f"a{ext}").write_bytes(buf.tobytes())
    assert read_image(tmp_path / f"a{ext}").shape == (h, w, 3)


def _bomb(path, w=16000, h=16000):
    """A small PNG whose header claims w x h pixels."""
    ok, buf = cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))
    data = bytearray(buf.tobytes())
    data[16:24] = struct.pack(">II", w, h)
    path.write_bytes(bytes(data))
    return path


def test_a_decompression_bomb_is_refused_before_decoding(tmp_path):
    f = _bomb(tmp_path / "bomb.png")
    assert f.stat().st_size < 1000
    with pytest.raises(ImageReadError, match=r"bomb.png: 16000x16000 pixels is more than"):
        read_image(f)


def test_garbage_and_missing_files_name_the_file(tmp_path):
    (tmp_path / "x.png").write_bytes(b"not an image at all")
    with pytest.raises(ImageReadError, match="x.png: not a readable image"):
        read_image(tmp_path / "x.png")
    with pytest.raises(ImageReadError, match="nope.png: cannot read"):
        read_image(tmp_path / "nope.png")


@pytest.mark.slow
def test_a_recording_frame_of_the_wrong_size_is_named(tmp_path):
    from sim.errors import RecordingError
    from sim.recording import Recording, record
    from sim.scene import Scene, SceneConfig

    scene = Scene(SceneConfig.from_toml("assets/scenes/ci.toml"))
    try:
        record(scene, tmp_path / "rec", seconds=0.02, fps=100)
    finally:
        scene.close()
    rec = Recording.open(tmp_path / "rec")
    assert rec.rgb(0).shape == (480, 640, 3) and rec.depth_z16(1).shape == (480, 640)
    cv2.imwrite(str(tmp_path / "rec/rgb/000001.png"), np.zeros((240, 320, 3), np.uint8))
    with pytest.raises(RecordingError, match=r"rgb/000001.png is 320x240 but camera.json says 640x480"):
        rec.rgb(1)
    _bomb(tmp_path / "rec/depth/000000.png")
    with pytest.raises(RecordingError, match=r"depth/000000.png: 16000x16000 pixels"):
        rec.depth_z16(0)

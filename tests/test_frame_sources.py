"""Frame sources: a recording folder and the ROS 2 bag exported from it deliver the same frames."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from harvest.cli import main
from perception.deproject import deproject
from perception.frames import FrameSource, RGBDFrame
from perception.sources.recording import RecordingSource
from perception.sources.rosbag import BagSource, BagTopics, matrix_from_quat, quat_from_matrix


def test_quaternions_agree_with_scipy():
    for R in Rotation.random(200, random_state=0).as_matrix():
        q = quat_from_matrix(R)
        x, y, z, w = Rotation.from_matrix(R).as_quat()
        assert np.allclose(q, np.sign(w or 1) * np.array([w, x, y, z]), atol=1e-12)
        assert np.allclose(matrix_from_quat(q), R, atol=1e-12)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    root = tmp_path_factory.mktemp("src")
    args = ["scene", "--config", "assets/scenes/ci.toml", "--seconds", "0.05", "--fps", "60", "--out", str(root / "rec")]
    assert main(args + ["--bag", str(root / "scene.db3")]) == 0
    from perception.sources.rosbag import write_bag

    write_bag(RecordingSource(root / "rec"), root / "scene.mcap")
    return root


@pytest.mark.parametrize("bag", ["scene.db3", "scene.mcap"])
def test_bag_round_trip_gives_the_recordings_frames(recorded, bag):
    rec, from_bag = list(RecordingSource(recorded / "rec")), list(BagSource(recorded / bag))
    assert isinstance(RecordingSource(recorded / "rec"), FrameSource) and len(rec) == 3 == len(from_bag)
    for a, b in zip(rec, from_bag):
        assert isinstance(b, RGBDFrame)
        assert abs(a.t_s - b.t_s) < 1e-9
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.depth, b.depth)
        ia, ib = a.intrinsics, b.intrinsics
        assert (ia.width, ia.height, ia.fx, ia.fy, ia.ppx, ia.ppy, ia.coeffs) == \
            (ib.width, ib.height, ib.fx, ib.fy, ib.ppx, ib.ppy, ib.coeffs)
        # ROS has one name (plumb_bob) for the rs2 Brown-Conrady pair: the rays must be the same ones
        uv = np.stack(np.meshgrid(np.linspace(0, ia.width - 1, 7), np.linspace(0, ia.height - 1, 5)), -1).reshape(-1, 2)
        np.testing.assert_array_equal(deproject(ia, uv, np.full(len(uv), 0.4)), deproject(ib, uv, np.full(len(uv), 0.4)))
        np.testing.assert_allclose(b.T_world_camera, a.T_world_camera, atol=1e-9, rtol=0)


def test_bag_topics_types_and_camera_info_read_back_with_rosbags(recorded):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    t, ts = BagTopics(), get_typestore(Stores.ROS2_HUMBLE)
    with Reader(recorded / "scene.db3") as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {t.color: "sensor_msgs/msg/Image", t.depth: "sensor_msgs/msg/Image",
                         t.camera_info: "sensor_msgs/msg/CameraInfo", t.tf: "tf2_msgs/msg/TFMessage"}
        conn = next(c for c in reader.connections if c.topic == t.camera_info)
        _, _, raw = next(reader.messages(connections=[conn]))
        info = ts.deserialize_cdr(raw, conn.msgtype)
    intr = next(iter(RecordingSource(recorded / "rec"))).intrinsics
    assert info.distortion_model == "plumb_bob" and (info.width, info.height) == (intr.width, intr.height)
    np.testing.assert_allclose(info.k, [intr.fx, 0, intr.ppx, 0, intr.fy, intr.ppy, 0, 0, 1])
    np.testing.assert_allclose(info.p, [intr.fx, 0, intr.ppx, 0, 0, intr.fy, intr.ppy, 0, 0, 0, 1, 0])


def test_bad_bag_paths_are_named(tmp_path, capsys):
    with pytest.raises(Exception, match="metadata.yaml"):
        list(BagSource(tmp_path))
    assert main(["scene", "--bag", str(tmp_path / "x.bag"), "--out", str(tmp_path / "r")]) == 2
    assert "--bag" in capsys.readouterr().err

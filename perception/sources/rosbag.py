"""ROS 2 bags (.db3 or .mcap) as frame sources and as an export format, with the `rosbags` package (no ROS).

Topics and types follow realsense-ros (names overridable): colour `sensor_msgs/Image` (rgb8 or bgr8), depth
aligned to colour `sensor_msgs/Image` (16UC1, millimetres), `sensor_msgs/CameraInfo` of the colour stream
(distortion model, D, K, R, P), and the camera pose on `/tf` (world -> the colour optical frame) when known.
A bag is a folder (metadata.yaml beside the .db3 or .mcap file), as `ros2 bag record -o PATH` writes it.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perception.deproject import Intrinsics
from perception.errors import ConfigError, RecordingError
from perception.frames import RGBDFrame


@dataclass(frozen=True)
class BagTopics:
    """Topic and frame names of a realsense-ros bag."""

    color: str = "/camera/camera/color/image_raw"
    depth: str = "/camera/camera/aligned_depth_to_color/image_raw"
    camera_info: str = "/camera/camera/color/camera_info"
    tf: str = "/tf"
    world_frame: str = "world"
    camera_frame: str = "camera_color_optical_frame"


# rs2 distortion model <-> ROS CameraInfo.distortion_model (realsense-ros reports Brown-Conrady as plumb_bob)
ROS_MODEL = {"none": "plumb_bob", "brown_conrady": "plumb_bob", "inverse_brown_conrady": "plumb_bob",
             "kannala_brandt4": "equidistant"}
STORAGE = {".db3": "SQLITE3", ".mcap": "MCAP"}


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z) unit quaternion of a rotation matrix (Shepperd's method, w >= 0)."""
    R = np.asarray(R, float)
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(1.0 + t)
        qs = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        qs = [0.0] * 4
        qs[0] = (R[k, j] - R[j, k]) / s
        qs[1 + i] = 0.25 * s
        qs[1 + j] = (R[j, i] + R[i, j]) / s
        qs[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.array(qs)
    return q * (1 if q[0] >= 0 else -1) / np.linalg.norm(q)


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a (w, x, y, z) quaternion."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _stamp(ts, t_s: float):
    ns = int(round(t_s * 1e9))
    return ts.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), ns


def _image(ts, header, img: np.ndarray, encoding: str):
    h, w = img.shape[:2]
    data = np.ascontiguousarray(img).view(np.uint8).reshape(-1)
    return ts.types["sensor_msgs/msg/Image"](header=header, height=h, width=w, encoding=encoding, is_bigendian=0,
                                             step=int(data.size // h), data=data)


def camera_info_msg(ts, header, intr: Intrinsics):
    """CameraInfo of the colour stream: K, P = [K | 0], R = I, D = the 5 rs2 coefficients."""
    K = [intr.fx, 0.0, intr.ppx, 0.0, intr.fy, intr.ppy, 0.0, 0.0, 1.0]
    P = [intr.fx, 0.0, intr.ppx, 0.0, 0.0, intr.fy, intr.ppy, 0.0, 0.0, 0.0, 1.0, 0.0]
    roi = ts.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return ts.types["sensor_msgs/msg/CameraInfo"](
        header=header, height=intr.height, width=intr.width, distortion_model=ROS_MODEL[intr.model],
        d=np.array(intr.coeffs, float), k=np.array(K), r=np.eye(3).reshape(-1), p=np.array(P),
        binning_x=0, binning_y=0, roi=roi)


def write_bag(frames: Iterable[RGBDFrame], path: str | Path, topics: BagTopics = BagTopics()) -> Path:
    """Write frames to a new ROS 2 bag folder; the storage (.db3 or .mcap) follows the path's suffix."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    path = Path(path)
    if path.suffix not in STORAGE:
        raise ConfigError("--bag", str(path), "must end in .db3 (sqlite3 storage) or .mcap")
    if path.exists():
        raise ConfigError("--bag", str(path), "exists already (a bag is written as a new folder)")
    ts = _typestore()
    tf_type = "tf2_msgs/msg/TFMessage"
    with Writer(path, version=8, storage_plugin=getattr(StoragePlugin, STORAGE[path.suffix])) as w:
        conns = {name: w.add_connection(getattr(topics, name), msgtype, typestore=ts) for name, msgtype in (
            ("color", "sensor_msgs/msg/Image"), ("depth", "sensor_msgs/msg/Image"),
            ("camera_info", "sensor_msgs/msg/CameraInfo"), ("tf", tf_type))}
        for f in frames:
            if not np.isclose(f.depth_units_m, 0.001):
                raise ConfigError("depth_units_m", f.depth_units_m, "ROS 16UC1 depth is in millimetres (0.001)")
            stamp, ns = _stamp(ts, f.t_s)
            header = ts.types["std_msgs/msg/Header"](stamp=stamp, frame_id=topics.camera_frame)
            msgs = [("color", _image(ts, header, f.rgb, "rgb8")), ("depth", _image(ts, header, f.depth, "16UC1")),
                    ("camera_info", camera_info_msg(ts, header, f.intrinsics))]
            if f.T_world_camera is not None:
                T = np.asarray(f.T_world_camera, float)
                q = quat_from_matrix(T[:3, :3])
                tr = ts.types["geometry_msgs/msg/Transform"](
                    translation=ts.types["geometry_msgs/msg/Vector3"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                    rotation=ts.types["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]))
                tfs = ts.types["geometry_msgs/msg/TransformStamped"](
                    header=ts.types["std_msgs/msg/Header"](stamp=stamp, frame_id=topics.world_frame),
                    child_frame_id=topics.camera_frame, transform=tr)
                msgs.append(("tf", ts.types[tf_type](transforms=[tfs])))
            for name, msg in msgs:
                w.write(conns[name], ns, ts.serialize_cdr(msg, conns[name].msgtype))
    return path


def _decode_image(msg) -> np.ndarray:
    h, w, enc = int(msg.height), int(msg.width), msg.encoding
    data = np.asarray(msg.data, np.uint8)
    if enc in ("rgb8", "bgr8"):
        img = data.reshape(h, int(msg.step))[:, :w * 3].reshape(h, w, 3)
        return np.ascontiguousarray(img[..., ::-1] if enc == "bgr8" else img)
    if enc in ("16UC1", "mono16"):
        dt = np.dtype(">u2" if msg.is_bigendian else "<u2")
        return data.reshape(h, int(msg.step)).view(dt)[:, :w].astype(np.uint16)
    raise RecordingError(f"image encoding {enc!r} is not supported (rgb8, bgr8, 16UC1)")


def intrinsics_from_camera_info(msg) -> Intrinsics:
    """rs2-style Intrinsics from a CameraInfo (plumb_bob -> brown_conrady, or none when D is all zero)."""
    K = np.asarray(msg.k, float).reshape(3, 3)
    d = [float(x) for x in np.asarray(msg.d, float)[:5]] + [0.0] * max(0, 5 - len(msg.d))
    model = {"plumb_bob": "brown_conrady", "equidistant": "kannala_brandt4"}.get(msg.distortion_model)
    if model is None:
        raise RecordingError(f"CameraInfo distortion_model {msg.distortion_model!r} is not supported")
    if not any(d):
        model = "none"
    return Intrinsics(int(msg.width), int(msg.height), K[0, 0], K[1, 1], K[0, 2], K[1, 2], model, tuple(d))


class BagSource:
    """Frames of a ROS 2 bag: each colour image with the depth image and camera info of the same stamp
    (nearest within `max_skew_s`), and the latest /tf pose of the camera frame, if any (else `T_world_camera`)."""

    def __init__(self, path: str | Path, topics: BagTopics = BagTopics(), max_skew_s: float = 0.005,
                 T_world_camera: np.ndarray | None = None) -> None:
        self.path, self.topics, self.max_skew_s = Path(path), topics, max_skew_s
        self.T_world_camera = None if T_world_camera is None else np.asarray(T_world_camera, float)
        if not (self.path / "metadata.yaml").is_file():
            raise ConfigError("bag", str(self.path), "is not a ROS 2 bag folder (no metadata.yaml)")

    def __iter__(self) -> Iterator[RGBDFrame]:
        from rosbags.rosbag2 import Reader

        ts, t = _typestore(), self.topics
        color, depth, info, poses = [], {}, None, []
        with Reader(self.path) as reader:
            wanted = {t.color, t.depth, t.camera_info, t.tf}
            conns = [c for c in reader.connections if c.topic in wanted]
            missing = {t.color, t.depth, t.camera_info} - {c.topic for c in conns}
            if missing:
                raise RecordingError(f"{self.path}: no messages on {sorted(missing)} (set the topic names)")
            for conn, _, raw in reader.messages(connections=conns):
                msg = ts.deserialize_cdr(raw, conn.msgtype)
                if conn.topic == t.tf:
                    for tr in msg.transforms:
                        if tr.child_frame_id == t.camera_frame and tr.header.frame_id == t.world_frame:
                            poses.append((self._ns(tr.header.stamp), tr.transform))
                    continue
                ns = self._ns(msg.header.stamp)
                if conn.topic == t.camera_info:
                    info = info or intrinsics_from_camera_info(msg)
                elif conn.topic == t.depth:
                    depth[ns] = _decode_image(msg)
                else:
                    color.append((ns, _decode_image(msg)))
        if info is None:
            raise RecordingError(f"{self.path}: no CameraInfo on {t.camera_info}")
        stamps = np.array(sorted(depth))
        for ns, rgb in color:
            j = int(np.argmin(np.abs(stamps - ns))) if stamps.size else -1
            if j < 0 or abs(stamps[j] - ns) > self.max_skew_s * 1e9:
                continue  # no depth frame for this colour frame
            yield RGBDFrame(ns / 1e9, rgb, depth[int(stamps[j])], info, 0.001, self._pose(poses, ns), {"stamp_ns": ns})

    @staticmethod
    def _ns(stamp) -> int:
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)

    def _pose(self, poses: list, ns: int) -> np.ndarray | None:
        before = [tr for t_ns, tr in poses if t_ns <= ns]
        if not before:
            return self.T_world_camera
        tr = before[-1]
        T = np.eye(4)
        T[:3, :3] = matrix_from_quat(np.array([tr.rotation.w, tr.rotation.x, tr.rotation.y, tr.rotation.z]))
        T[:3, 3] = [tr.translation.x, tr.translation.y, tr.translation.z]
        return T

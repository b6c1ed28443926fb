"""Tests of perception.deproject against pyrealsense2's rsutil functions."""

import json

import numpy as np
import pytest

rs = pytest.importorskip("pyrealsense2")

from perception.deproject import (  # noqa: E402
    GeometryError,
    Intrinsics,
    IntrinsicsError,
    camera_to_world,
    deproject,
    project,
    reproject,
)

COEFFS = {
    "none": (0.0, 0.0, 0.0, 0.0, 0.0),
    "brown_conrady": (0.12, -0.25, 0.0015, -0.002, 0.08),
    "inverse_brown_conrady": (-0.06, 0.09, 0.001, 0.0012, -0.03),
    "kannala_brandt4": (-0.012, 0.035, -0.021, 0.004, 0.0),
}
CAMERA_JSON = {"width": 640, "height": 480, "fx": 610.5, "fy": 608.25, "ppx": 318.7, "ppy": 242.1,
               "model": "inverse_brown_conrady", "coeffs": [0, 0, 0, 0, 0], "depth_scale": 0.001,
               "depth_format": "z16", "fps": 90}


def make(model: str) -> Intrinsics:
    """Return a D435i-colour-like intrinsics with the test coefficients of ``model``."""
    return Intrinsics(640, 480, 610.5, 608.25, 318.7, 242.1, model, COEFFS[model])


def random_pixels(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Return n random pixels over the whole image (incl. corners) and depths in [0.1, 2] m."""
    rng = np.random.default_rng(seed)
    uv = rng.uniform([-0.5, -0.5], [639.5, 479.5], size=(n, 2))
    uv[:4] = [[0, 0], [639, 0], [0, 479], [639, 479]]
    return uv, rng.uniform(0.1, 2.0, size=n)


@pytest.mark.parametrize("model", list(COEFFS))
def test_deproject_matches_pyrealsense2(model):
    intr = make(model)
    uv, z = random_pixels(300, seed=len(model))
    ours = deproject(intr, uv, z)
    rs_intr = intr.to_rs()
    ref = np.array([rs.rs2_deproject_pixel_to_point(rs_intr, [float(u), float(v)], float(d))
                    for (u, v), d in zip(uv, z)])
    # rs computes in float32 (eps 1.2e-7); at <= 2 m and |x/z| < 0.7 that is well under 1e-6 m.
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-6)
    assert np.all(ours[:, 2] == z)


@pytest.mark.parametrize("model", list(COEFFS))
def test_project_matches_pyrealsense2(model):
    intr = make(model)
    uv, z = random_pixels(300, seed=7 + len(model))
    pts = deproject(intr, uv, z)
    rs_intr = intr.to_rs()
    ref = np.array([rs.rs2_project_point_to_pixel(rs_intr, [float(a) for a in p]) for p in pts])
    ours = project(intr, pts)
    # float32 pixel coordinates of ~640 carry ~6e-5 px of rounding.
    np.testing.assert_allclose(ours, ref, rtol=0, atol=2e-4)


@pytest.mark.parametrize("model", list(COEFFS))
def test_round_trip_recovers_pixels(model):
    intr = make(model)
    uv, z = random_pixels(500, seed=3)
    back = project(intr, deproject(intr, uv, z))
    np.testing.assert_allclose(back, uv, atol=1e-4)  # KB4: 4 Newton steps leave ~2e-5 px


def test_kannala_brandt_with_zero_coeffs_is_not_pinhole():
    kb = Intrinsics(640, 480, 300.0, 300.0, 320.0, 240.0, "kannala_brandt4", (0, 0, 0, 0, 0))
    pin = Intrinsics(640, 480, 300.0, 300.0, 320.0, 240.0, "none")
    uv = np.array([[639.0, 479.0]])
    assert np.abs(deproject(kb, uv, 1.0) - deproject(pin, uv, 1.0)).max() > 0.1


def test_pinhole_known_point_and_broadcast_shapes():
    intr = Intrinsics(640, 480, 400.0, 400.0, 320.0, 240.0)
    uv = np.array([[[320.0, 240.0], [720.0, 40.0]]])  # (1, 2, 2)
    p = deproject(intr, uv, 2.0)
    assert p.shape == (1, 2, 3)
    np.testing.assert_allclose(p[0], [[0, 0, 2.0], [2.0, -1.0, 2.0]])
    np.testing.assert_allclose(project(intr, p), uv)


def test_project_behind_camera_is_nan():
    intr = make("none")
    assert np.isnan(project(intr, np.array([0.1, 0.2, -1.0]))).all()


def test_camera_to_world_applies_rotation_then_translation():
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90 deg about z
    T[:3, 3] = [1.0, 2.0, 3.0]
    np.testing.assert_allclose(camera_to_world(T, np.array([[1.0, 0, 0], [0, 0, 2.0]])),
                               [[1.0, 3.0, 3.0], [1.0, 2.0, 5.0]])
    with pytest.raises(GeometryError, match="T_world_camera"):
        camera_to_world(np.eye(3), np.zeros(3))


def test_reproject_by_hand():
    intr = Intrinsics(640, 480, 400.0, 400.0, 320.0, 240.0)
    uv = np.array([[420.0, 300.0], [320.0, 240.0]])
    T0 = np.eye(4)
    np.testing.assert_allclose(reproject(intr, T0, T0, uv, 0.5), uv)
    forward = np.eye(4)
    forward[2, 3] = 0.1  # 0.1 m along the view: a point at 0.5 m is then at 0.4 m, 1.25x farther from the centre
    np.testing.assert_allclose(reproject(intr, T0, forward, uv, 0.5), [[320 + 100 * 1.25, 240 + 60 * 1.25], uv[1]])
    side = np.eye(4)
    side[0, 3] = 0.02  # 2 cm to the right: the image moves left by fx * 0.02 / 0.5 = 16 px
    np.testing.assert_allclose(reproject(intr, T0, side, uv, 0.5), uv - [16.0, 0.0])
    assert np.isnan(reproject(intr, T0, forward, uv, 0.05)).all()  # behind the camera after the move
    with pytest.raises(GeometryError, match="T_world_to"):
        reproject(intr, T0, np.eye(3), uv, 0.5)


def test_from_json_reads_file_and_dict(tmp_path):
    path = tmp_path / "camera.json"
    path.write_text(json.dumps(CAMERA_JSON))
    a = Intrinsics.from_json(path)
    b = Intrinsics.from_json(CAMERA_JSON)
    assert a == b and a.fx == 610.5 and a.model == "inverse_brown_conrady" and a.coeffs == (0.0,) * 5
    assert a.to_rs().model == rs.distortion.inverse_brown_conrady


@pytest.mark.parametrize("change, field", [
    ({"fx": None}, "fx"),
    ({"width": 0}, "width"),
    ({"fy": -1.0}, "fy"),
    ({"model": "fisheye42"}, "model"),
    ({"model": "modified_brown_conrady"}, "model"),
    ({"coeffs": [0, 0, 0]}, "coeffs"),
    ({"ppx": float("nan")}, "ppx"),
])
def test_from_json_bad_field_is_named(change, field):
    data = {**CAMERA_JSON, **change}
    with pytest.raises(IntrinsicsError) as info:
        Intrinsics.from_json(data)
    assert info.value.field == field


def test_from_json_missing_field_is_named(tmp_path):
    data = dict(CAMERA_JSON)
    del data["ppy"]
    with pytest.raises(IntrinsicsError, match="ppy.*missing"):
        Intrinsics.from_json(data)
    with pytest.raises(IntrinsicsError, match="camera.json"):
        Intrinsics.from_json(tmp_path / "nope.json")


def test_bad_pixel_shape_raises():
    with pytest.raises(GeometryError, match="uv"):
        deproject(make("none"), np.zeros((4, 3)), 1.0)

"""Camera intrinsics and pixel <-> camera-frame point maps, exactly as librealsense's rsutil.h.

Pixel centres are integers (docs/recording-format.md); depth is planar z along the optical axis.
The maths follows ``rs2_deproject_pixel_to_point`` / ``rs2_project_point_to_pixel`` of
pyrealsense2 2.59 model by model, with the same fixed iteration counts (10 fixed-point steps for
the two Brown-Conrady models, at most 4 Newton steps for Kannala-Brandt 4), but vectorised and in
float64 where librealsense computes in float32.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from perception.errors import ConfigError

MODELS: tuple[str, ...] = ("none", "brown_conrady", "inverse_brown_conrady", "kannala_brandt4")
# rs.distortion members that rsutil.h cannot invert (no undistortion / project and deproject disagree).
UNSUPPORTED_MODELS: tuple[str, ...] = ("modified_brown_conrady", "ftheta")
INTRINSICS_FIELDS: tuple[str, ...] = ("width", "height", "fx", "fy", "ppx", "ppy", "model", "coeffs")
BROWN_CONRADY_ITERATIONS = 10  # rsutil.h: "10 iterations determined empirically"
KANNALA_BRANDT_NEWTON_STEPS = 4
FLT_EPSILON = float(np.finfo(np.float32).eps)


class IntrinsicsError(ConfigError):
    """An intrinsics field (or a camera.json entry) is missing or holds a bad value."""


class GeometryError(ConfigError):
    """A pixel, depth, point or pose array passed to the projection functions has a bad shape."""


def _finite_number(field: str, value: Any, *, positive: bool = False) -> float:
    """Return ``value`` as a float, raising IntrinsicsError unless it is finite (and > 0 if ``positive``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise IntrinsicsError(field, value, "must be a number")
    if not np.isfinite(value) or (positive and value <= 0):
        raise IntrinsicsError(field, value, "must be finite" + (" and > 0" if positive else ""))
    return float(value)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole-plus-distortion intrinsics with RealSense field names (pixels; coeffs as rs2_intrinsics)."""

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    model: str = "none"
    coeffs: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        """Validate every field; raise IntrinsicsError naming the first bad one."""
        for field in ("width", "height"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
                raise IntrinsicsError(field, value, "must be a positive integer (pixels)")
        for field in ("fx", "fy"):
            object.__setattr__(self, field, _finite_number(field, getattr(self, field), positive=True))
        for field in ("ppx", "ppy"):
            object.__setattr__(self, field, _finite_number(field, getattr(self, field)))
        if self.model in UNSUPPORTED_MODELS:
            raise IntrinsicsError("model", self.model, f"rsutil.h cannot invert this model; use one of {MODELS}")
        if self.model not in MODELS:
            raise IntrinsicsError("model", self.model, f"unknown distortion model; use one of {MODELS}")
        coeffs = tuple(self.coeffs) if isinstance(self.coeffs, (list, tuple, np.ndarray)) else None
        if coeffs is None or len(coeffs) != 5:
            raise IntrinsicsError("coeffs", self.coeffs, "must be a list of 5 distortion coefficients")
        object.__setattr__(self, "coeffs", tuple(_finite_number("coeffs", c) for c in coeffs))

    @classmethod
    def from_json(cls, source: str | Path | Mapping[str, Any]) -> Intrinsics:
        """Read the intrinsics from a camera.json path or its parsed dict (extra fields are ignored)."""
        if isinstance(source, Mapping):
            data = source
        else:
            try:
                data = json.loads(Path(source).read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise IntrinsicsError("camera.json", str(source), f"cannot be read: {exc}") from exc
            if not isinstance(data, Mapping):
                raise IntrinsicsError("camera.json", str(source), "must hold a JSON object")
        missing = [f for f in INTRINSICS_FIELDS if f not in data]
        if missing:
            raise IntrinsicsError(missing[0], None, "missing from camera.json")
        return cls(**{f: data[f] for f in INTRINSICS_FIELDS})

    def to_rs(self) -> Any:
        """Build the equivalent ``pyrealsense2.intrinsics``."""
        import pyrealsense2 as rs

        intr = rs.intrinsics()
        intr.width, intr.height = int(self.width), int(self.height)
        intr.fx, intr.fy, intr.ppx, intr.ppy = self.fx, self.fy, self.ppx, self.ppy
        intr.model = getattr(rs.distortion, self.model)
        intr.coeffs = list(self.coeffs)
        return intr


def _undistort_brown_conrady(x: np.ndarray, y: np.ndarray, c: tuple[float, ...],
                             inverse: bool) -> tuple[np.ndarray, np.ndarray]:
    """Invert the (inverse_)brown_conrady forward model by rsutil.h's 10 fixed-point steps."""
    xo, yo = x, y
    for _ in range(BROWN_CONRADY_ITERATIONS):
        r2 = x * x + y * y
        icdist = 1.0 / (1.0 + ((c[4] * r2 + c[1]) * r2 + c[0]) * r2)
        # inverse_brown_conrady evaluates the tangential term on the radially re-distorted estimate.
        xq, yq = (x / icdist, y / icdist) if inverse else (x, y)
        delta_x = 2 * c[2] * xq * yq + c[3] * (r2 + 2 * xq * xq)
        delta_y = 2 * c[3] * xq * yq + c[2] * (r2 + 2 * yq * yq)
        x = (xo - delta_x) * icdist
        y = (yo - delta_y) * icdist
    return x, y


def _undistort_kannala_brandt4(x: np.ndarray, y: np.ndarray, c: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Solve theta*(1+k1 t^2+..+k4 t^8) = r_d by up to 4 Newton steps (per-element early stop as rsutil.h)."""
    rd = np.maximum(np.sqrt(x * x + y * y), FLT_EPSILON)
    theta = rd.copy()
    theta2 = rd * rd
    active = np.ones_like(rd, dtype=bool)
    for _ in range(KANNALA_BRANDT_NEWTON_STEPS):
        f = theta * (1 + theta2 * (c[0] + theta2 * (c[1] + theta2 * (c[2] + theta2 * c[3])))) - rd
        active &= np.abs(f) >= FLT_EPSILON
        df = 1 + theta2 * (3 * c[0] + theta2 * (5 * c[1] + theta2 * (7 * c[2] + 9 * theta2 * c[3])))
        theta = np.where(active, theta - f / df, theta)
        theta2 = theta * theta
    scale = np.tan(theta) / rd
    return x * scale, y * scale


def deproject(intrinsics: Intrinsics, uv: np.ndarray, depth_m: np.ndarray | float) -> np.ndarray:
    """Map pixels (..., 2) with planar depths (...) to camera-frame points (..., 3), as rs2_deproject_pixel_to_point."""
    uv = np.asarray(uv, dtype=float)
    if uv.ndim < 1 or uv.shape[-1] != 2:
        raise GeometryError("uv", f"shape {uv.shape}", "pixels need shape (..., 2)")
    z = np.asarray(depth_m, dtype=float)
    x = (uv[..., 0] - intrinsics.ppx) / intrinsics.fx
    y = (uv[..., 1] - intrinsics.ppy) / intrinsics.fy
    c = intrinsics.coeffs
    if intrinsics.model in ("brown_conrady", "inverse_brown_conrady"):
        x, y = _undistort_brown_conrady(x, y, c, inverse=intrinsics.model == "inverse_brown_conrady")
    elif intrinsics.model == "kannala_brandt4":
        x, y = _undistort_kannala_brandt4(x, y, c)
    try:
        x, y, z = np.broadcast_arrays(x, y, z)
    except ValueError as exc:
        raise GeometryError("depth_m", f"shape {np.shape(depth_m)}", f"does not broadcast with uv {uv.shape}") from exc
    return np.stack([z * x, z * y, z], axis=-1)


def project(intrinsics: Intrinsics, points: np.ndarray) -> np.ndarray:
    """Map camera-frame points (..., 3) to pixels (..., 2), as rs2_project_point_to_pixel; NaN where z <= 0."""
    p = np.asarray(points, dtype=float)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise GeometryError("points", f"shape {p.shape}", "points need shape (..., 3)")
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(p[..., 2] > 0, p[..., 2], np.nan)
        x = p[..., 0] / z
        y = p[..., 1] / z
    c = intrinsics.coeffs
    if intrinsics.model in ("brown_conrady", "inverse_brown_conrady"):
        r2 = x * x + y * y
        f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2
        # brown_conrady takes the tangential term on the undistorted x, y; inverse on the radially scaled ones.
        tx, ty = (x * f, y * f) if intrinsics.model == "inverse_brown_conrady" else (x, y)
        x, y = (x * f + 2 * c[2] * tx * ty + c[3] * (r2 + 2 * tx * tx),
                y * f + 2 * c[3] * tx * ty + c[2] * (r2 + 2 * ty * ty))
    elif intrinsics.model == "kannala_brandt4":
        r = np.maximum(np.sqrt(x * x + y * y), FLT_EPSILON)
        theta = np.arctan(r)
        theta2 = theta * theta
        rd = theta * (1 + theta2 * (c[0] + theta2 * (c[1] + theta2 * (c[2] + theta2 * c[3]))))
        x, y = x * rd / r, y * rd / r
    return np.stack([x * intrinsics.fx + intrinsics.ppx, y * intrinsics.fy + intrinsics.ppy], axis=-1)


def camera_to_world(T_world_camera: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Transform camera-frame points (..., 3) to the world frame with the 4x4 pose T_world_camera."""
    T = np.asarray(T_world_camera, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise GeometryError("T_world_camera", f"shape {T.shape}", "must be a finite 4x4 homogeneous transform")
    p = np.asarray(points, dtype=float)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise GeometryError("points", f"shape {p.shape}", "points need shape (..., 3)")
    return p @ T[:3, :3].T + T[:3, 3]


def reproject(intrinsics: Intrinsics, T_world_from: np.ndarray, T_world_to: np.ndarray, uv: np.ndarray,
              depth_m: np.ndarray | float) -> np.ndarray:
    """Pixels (..., 2) of points at planar depths (...) in the camera at pose T_world_from, as the same camera sees
    them from pose T_world_to (the image motion of a still scene under the camera's own move); NaN behind it."""
    T0, T1 = np.asarray(T_world_from, float), np.asarray(T_world_to, float)
    for name, T in (("T_world_from", T0), ("T_world_to", T1)):
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise GeometryError(name, f"shape {T.shape}", "must be a finite 4x4 homogeneous transform")
    world = camera_to_world(T0, deproject(intrinsics, uv, depth_m))
    return project(intrinsics, (world - T1[:3, 3]) @ T1[:3, :3])

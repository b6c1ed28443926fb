"""The wrist RGB-D camera emulating an Intel RealSense D435i: config, intrinsics, pose and projection.

Colour and depth come from one MuJoCo camera with the colour stream's intrinsics, which is what a
user of `rs.align(rs.stream.color)` receives: depth registered pixel-for-pixel to colour. The
stereo noise model uses the *depth imager's* focal length (sim.depth_noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from perception import d435
from perception.checks import Checked, Number, OneOf, fraction, integer, non_negative, pair, positive, spec
from perception.deproject import Intrinsics
from perception.deproject import project as project_point_to_pixel
from sim.errors import ConfigError

# Per resolution: colour intrinsics, depth-imager focal length and min-Z (perception.d435, the one place).
D435I_MODES = d435.MODES


@dataclass(frozen=True)
class CameraConfig(Checked):
    """D435i-like RGB-D stream: resolution, rate, and the depth noise model's parameters."""

    PREFIX = "camera"
    resolution: str = spec("640x480", OneOf(tuple(D435I_MODES)), "colour (and aligned depth) stream size WxH")
    fps: float = spec(90.0, Number(1.0, 300.0, unit="Hz"), "frame rate")
    noise: str = spec("d435", OneOf(("d435", "ideal")), "d435 depth noise, or ideal noise-free depth (controls)")
    subpixel_px: float = spec(d435.SUBPIXEL_PX, positive("px"), "stereo matcher subpixel RMS (Intel's s)")
    baseline_m: float = spec(d435.BASELINE_M, positive("m", 1.0), "stereo baseline")
    max_z_m: float = spec(6.0, positive("m"), "farthest valid depth")
    noise_correlation_px: float = spec(1.5, non_negative("px"), "std of the Gaussian blur that correlates disparity noise")
    correlated_fraction: float = spec(0.8, fraction(), "share of disparity-noise variance that is spatially correlated")
    bias_sigma: float = spec(0.004, non_negative(), "per-episode depth scale error, relative (0.4 %)")
    thin_structure_px: tuple[float, float] = spec((1.0, 2.0), pair(0.0, 50.0, "px"),
                                                  "stems narrower than this (depth px) lose depth")
    edge_band_px: int = spec(1, integer(0, 50, "px"), "half-width of the band at depth discontinuities")
    edge_jump_m: float = spec(0.03, positive("m"), "depth jump that makes an edge")
    edge_fatten_probability: float = spec(0.5, fraction(), "background-side band pixel takes the foreground depth")
    edge_flying_probability: float = spec(0.25, fraction(), "... or a value between the two (else a hole)")
    edge_foreground_hole_probability: float = spec(0.1, fraction(), "foreground band pixel loses its depth")
    depth_units_m: float = spec(d435.DEPTH_UNITS_M, positive("m"), "metres per z16 depth unit")

    def check(self) -> None:
        if self.edge_fatten_probability + self.edge_flying_probability > 1.0:
            raise ConfigError("camera.edge_flying_probability", self.edge_flying_probability,
                              f"must be in [0, {1.0 - self.edge_fatten_probability:g}] "
                              "(1 - camera.edge_fatten_probability)")

    @property
    def width(self) -> int:
        return int(self.resolution.split("x")[0])

    @property
    def height(self) -> int:
        return int(self.resolution.split("x")[1])

    @property
    def mode(self) -> dict:
        return D435I_MODES[self.resolution]

    @property
    def min_z_m(self) -> float:
        return self.mode["min_z_m"]

    @property
    def depth_focal_px(self) -> float:
        return self.mode["depth_focal_px"]


@dataclass(frozen=True)
class CameraIntrinsics(Intrinsics):
    """The simulated colour camera: perception's one camera model (RealSense field names, pixel centres at
    integer coordinates) with the simulator's constructor, K, field of view and camera.json writer."""

    model: str = d435.COLOR_DISTORTION_MODEL  # what the D435i's colour stream reports

    @classmethod
    def from_config(cls, cfg: CameraConfig) -> CameraIntrinsics:
        m = cfg.mode
        return cls(cfg.width, cfg.height, m["fx"], m["fy"], m["ppx"], m["ppy"])

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.ppx], [0, self.fy, self.ppy], [0, 0, 1.0]])

    @property
    def fovy_deg(self) -> float:
        return math.degrees(2 * math.atan(self.height / 2 / self.fy))

    def to_json(self, cfg: CameraConfig) -> dict:
        """camera.json content (see docs/recording-format.md)."""
        return {
            "width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
            "ppx": self.ppx, "ppy": self.ppy, "model": self.model, "coeffs": list(self.coeffs),
            "depth_scale": cfg.depth_units_m, "depth_format": "z16", "fps": cfg.fps,
            "baseline_m": cfg.baseline_m, "depth_focal_px": cfg.depth_focal_px, "subpixel_px": cfg.subpixel_px,
            "min_z_m": cfg.min_z_m, "max_z_m": cfg.max_z_m, "noise": cfg.noise,
        }


def configure_mujoco_camera(cam: mujoco.MjsCamera, intr: CameraIntrinsics) -> None:
    """Give a MuJoCo camera these intrinsics (principal-point sign as measured: cx = (W-1)/2 - px)."""
    cam.resolution = [intr.width, intr.height]
    cam.sensor_size = [intr.width * 1e-6, intr.height * 1e-6]  # 1 um pixels: lengths only set units
    cam.focal_pixel = [intr.fx, intr.fy]
    cam.principal_pixel = [(intr.width - 1) / 2 - intr.ppx, (intr.height - 1) / 2 - intr.ppy]


def camera_pose(d: mujoco.MjData, cam_id: int) -> np.ndarray:
    """T_world_camera (4x4) in the RealSense/OpenCV convention (x right, y down, z forward)."""
    R_mj = d.cam_xmat[cam_id].reshape(3, 3)  # columns: MuJoCo camera x, y (up), z (backwards)
    T = np.eye(4)
    T[:3, :3] = R_mj @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = d.cam_xpos[cam_id]
    return T


def project(intr: CameraIntrinsics, T_world_camera: np.ndarray, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project (..., 3) world points to (..., 2) pixels and (...) planar depths: the camera-frame point
    R^T (p - t), then perception's one camera model (rs2_project_point_to_pixel; NaN pixels behind the camera)."""
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    p = (np.asarray(points_world, float) - t) @ R  # (..., 3) camera frame: R^T (p - t)
    return project_point_to_pixel(intr, p), p[..., 2]


def in_image(intr: CameraIntrinsics, T_world_camera: np.ndarray, point_world: np.ndarray, margin_px: float) -> bool:
    """Whether a world point lies in front of the camera and projects at least margin_px inside the image's edges."""
    px, z = project(intr, T_world_camera, point_world)
    if not (z > 0 and np.isfinite(px).all()):
        return False
    return bool(margin_px <= px[0] <= intr.width - 1 - margin_px and margin_px <= px[1] <= intr.height - 1 - margin_px)

"""Sample z16 depth frames at (tracked) keypoint pixels, in metres.

Pixel convention (docs/recording-format.md): integer coordinates are pixel centres, so pixel
column ``c`` covers u in [c - 0.5, c + 0.5). The nearest pixel of u is ``floor(u + 0.5)``
(halves round up, towards +u / +v). A pixel whose centre lies outside the image, a NaN pixel
coordinate or a depth of 0 (z16 "no depth") gives NaN.

``window_px=1`` is the paper's single-pixel sample. An odd ``window_px`` > 1 takes the median of
the valid (non-zero, inside the image) depths in the window centred on the nearest pixel.
"""

from __future__ import annotations

import numpy as np

from perception.errors import ConfigError
from perception.fusion import median_of_valid


class SamplingError(ConfigError):
    """A depth-sampling argument (frames, pixels, window or scale) holds a bad value."""


def nearest_pixel(uv_px: np.ndarray) -> np.ndarray:
    """Integer (column, row) of the pixel whose centre is nearest to each (u, v); halves round up."""
    return np.floor(np.asarray(uv_px, dtype=float) + 0.5)


def sample_depth(depth_z16: np.ndarray, uv_px: np.ndarray, depth_scale_m: float = 0.001,
                 window_px: int = 1) -> np.ndarray:
    """Depth in metres of frames (N, H, W) at pixels (..., N, 2) -> (...); a single (H, W) frame takes (..., 2)."""
    depth = np.asarray(depth_z16)
    uv = np.asarray(uv_px, dtype=float)
    if depth.ndim not in (2, 3) or depth.dtype.kind not in "ui":
        raise SamplingError("depth_z16", f"{depth.dtype} shape {depth.shape}",
                            "needs integer z16 frames of shape (H, W) or (N, H, W)")
    if isinstance(window_px, bool) or not isinstance(window_px, (int, np.integer)) or window_px < 1 \
            or window_px % 2 == 0:
        raise SamplingError("window_px", window_px, "must be an odd positive integer")
    if not (np.isfinite(depth_scale_m) and depth_scale_m > 0):
        raise SamplingError("depth_scale_m", depth_scale_m, "must be a finite number > 0")
    single = depth.ndim == 2
    if single:
        depth, uv = depth[None], uv[..., None, :]
    n, h, w = depth.shape
    if uv.ndim < 2 or uv.shape[-1] != 2 or uv.shape[-2] != n:
        raise SamplingError("uv_px", f"shape {np.asarray(uv_px).shape}",
                            f"needs shape (..., {n}, 2) for {n} frames" if not single else "needs shape (..., 2)")
    centre = nearest_pixel(uv)
    half = window_px // 2
    offsets = np.arange(-half, half + 1)
    dv, du = np.meshgrid(offsets, offsets, indexing="ij")
    cols = centre[..., 0, None] + du.ravel()  # (..., N, window^2)
    rows = centre[..., 1, None] + dv.ravel()
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)  # NaN compares False
    if window_px > 1:  # a window only counts pixels whose centre pixel is inside the image
        inside &= (np.isfinite(centre).all(axis=-1) & (centre[..., 0] >= 0) & (centre[..., 0] < w)
                   & (centre[..., 1] >= 0) & (centre[..., 1] < h))[..., None]
    frame = np.broadcast_to(np.arange(n)[:, None], cols.shape)
    raw = depth[frame, np.where(inside, rows, 0).astype(np.intp), np.where(inside, cols, 0).astype(np.intp)]
    valid = inside & (raw > 0)
    z = median_of_valid(raw.astype(float), valid) * depth_scale_m
    return z[..., 0] if single else z

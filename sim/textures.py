"""Procedural textures (numpy RGB uint8) for leaves, buds, bark, soil, background foliage and sky.

Contrast is placed at the 2-10 px scale the wrist camera sees at 0.3-0.6 m, because that is
what lets Lucas-Kanade track a leaf (a flat-colour leaf cannot be tracked; see docs).
"""

from __future__ import annotations

import cv2
import numpy as np


def _noise(rng: np.random.Generator, shape: tuple[int, int], sigma_px: float) -> np.ndarray:
    """Gaussian-blurred white noise normalised to zero mean and unit std."""
    n: np.ndarray = rng.standard_normal(shape).astype(np.float32)
    if sigma_px > 0:
        n = cv2.GaussianBlur(n, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT)
    return (n - n.mean()) / (n.std() + 1e-9)


def _to_u8(rgb: np.ndarray) -> np.ndarray:
    """Clip a float image in [0,1] to uint8."""
    return np.ascontiguousarray(np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8))


def leaf(rng: np.random.Generator, young: bool, width: int = 256, height: int = 96) -> np.ndarray:
    """A leaf blade: midrib, pinnate veins, mottling and fine spots; rows run across the blade."""
    u = np.linspace(0.0, 1.0, width)[None, :]  # along the midrib (texture columns)
    v = np.linspace(-1.0, 1.0, height)[:, None]  # across the blade (texture rows)
    if young:  # tender yellow-green, paler towards the margin
        base = np.array([0.52, 0.70, 0.22]) + rng.normal(0, 0.04, 3)
    else:  # mature, dark glossy green
        base = np.array([0.16, 0.36, 0.10]) + rng.normal(0, 0.03, 3)
    shade = 1.0 + 0.18 * np.abs(v) * (1.0 if young else -0.5)
    mottle = 0.10 * _noise(rng, (height, width), 6.0) + 0.06 * _noise(rng, (height, width), 2.0)
    # Veins: lines leaving the midrib at ~50 degrees towards the tip.
    n_veins = rng.integers(9, 13)
    phase = (u * n_veins - np.abs(v) * 0.9) % 1.0
    veins = np.exp(-((phase - 0.5) ** 2) / 0.004)
    midrib = np.exp(-(v**2) / 0.0015)
    # Spots 2-4 texels across: survive minification to the pixel footprint.
    spots = (_noise(rng, (height, width), 1.0) > 1.6).astype(np.float32)
    lum = shade * (1.0 + mottle) + 0.22 * veins + 0.45 * midrib + 0.25 * spots
    rgb = base[None, None, :] * lum[..., None]
    rgb[..., 0] += 0.05 * midrib  # midrib a little yellower
    return _to_u8(rgb)


def bud(rng: np.random.Generator, width: int = 128, height: int = 64) -> np.ndarray:
    """The apical bud: silvery white-green with fine hair streaks (Pu-erh 'silver tips')."""
    base = np.array([0.78, 0.84, 0.66]) + rng.normal(0, 0.03, 3)
    hair = _noise(rng, (height, width), 0.6)
    streak = cv2.blur(_noise(rng, (height, width), 0.0), (9, 1))
    lum = 1.0 + 0.10 * hair + 0.18 * streak / (streak.std() + 1e-9) * 0.5
    green = np.linspace(0.9, 1.05, width)[None, :, None]  # greener at the base
    rgb = base[None, None, :] * lum[..., None] * green
    return _to_u8(rgb)


def bark(rng: np.random.Generator, width: int = 128, height: int = 256) -> np.ndarray:
    """Grey-brown bark with lengthwise fissures and lichen flecks."""
    base = np.array([0.36, 0.28, 0.20]) + rng.normal(0, 0.02, 3)
    fissures = cv2.blur(_noise(rng, (height, width), 0.0), (1, 25))
    fissures = fissures / (fissures.std() + 1e-9)
    lichen = (_noise(rng, (height, width), 3.0) > 1.8).astype(np.float32)
    lum = 1.0 + 0.25 * fissures + 0.08 * _noise(rng, (height, width), 1.0)
    rgb = base[None, None, :] * lum[..., None]
    rgb = rgb * (1 - lichen[..., None] * 0.5) + lichen[..., None] * np.array([0.55, 0.58, 0.45]) * 0.5
    return _to_u8(rgb)


def soil(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Red-brown Yunnan soil with leaf litter."""
    base = np.array([0.45, 0.30, 0.20]) + rng.normal(0, 0.02, 3)
    lum = 1.0 + 0.15 * _noise(rng, (size, size), 4.0) + 0.10 * _noise(rng, (size, size), 1.0)
    litter = (_noise(rng, (size, size), 2.0) > 1.5)[..., None]
    rgb = base[None, None, :] * lum[..., None]
    rgb = np.where(litter, np.array([0.30, 0.33, 0.12]) * lum[..., None], rgb)
    return _to_u8(rgb)


def foliage(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Distant canopy: dark green blobs with lit edges, for the background."""
    base = np.array([0.12, 0.30, 0.10])
    blobs = _noise(rng, (size, size), 5.0)
    fine = _noise(rng, (size, size), 1.5)
    lum = 1.0 + 0.35 * np.tanh(blobs) + 0.15 * fine
    return _to_u8(base[None, None, :] * lum[..., None])

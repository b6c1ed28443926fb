"""Rotations as pure functions (one implementation each)."""

from __future__ import annotations

import math

import numpy as np


def azimuth_unit(azimuth_deg: float) -> np.ndarray:
    """Horizontal unit vector at an azimuth about +z, from +x (deg)."""
    th = math.radians(azimuth_deg)
    return np.array([math.cos(th), math.sin(th), 0.0])


def axis_rotation(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """(3, 3) rotation by `angle_rad` about the direction `axis` (right hand; Rodrigues' formula)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle_rad) * K + (1 - math.cos(angle_rad)) * (K @ K)

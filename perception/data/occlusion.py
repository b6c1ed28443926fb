"""Black-rectangle occlusion: covered keypoints stay labelled but become v=1 (labelled, not visible)."""

from __future__ import annotations

import numpy as np

from perception.data.sample import Instance, Sample
from perception.keypoints import VIS_PARTLY_OCCLUDED, VIS_VISIBLE


def random_rects(
    rng: np.random.Generator, width: int, height: int, count_max: int, size_min_fraction: float,
    size_max_fraction: float,
) -> np.ndarray:
    """1..count_max integer rectangles (K, 4) [x0, y0, x1, y1) with sides a random fraction of the image side."""
    count = int(rng.integers(1, count_max + 1))
    sides = rng.uniform(size_min_fraction, size_max_fraction, size=(count, 2)) * [width, height]
    sides = np.maximum(np.rint(sides), 1).astype(np.int64)
    x0 = rng.integers(0, np.maximum(width - sides[:, 0], 0) + 1)
    y0 = rng.integers(0, np.maximum(height - sides[:, 1], 0) + 1)
    return np.stack([x0, y0, x0 + sides[:, 0], y0 + sides[:, 1]], axis=1)


def covered(points: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """Boolean mask of the (N, 2) points whose pixel lies in any rectangle [x0, x1) x [y0, y1)."""
    px = np.rint(points).astype(np.int64)
    hit = np.zeros(len(points), dtype=bool)
    for x0, y0, x1, y1 in rects:
        hit |= (px[:, 0] >= x0) & (px[:, 0] < x1) & (px[:, 1] >= y0) & (px[:, 1] < y1)
    return hit


def occlude(sample: Sample, rects: np.ndarray) -> Sample:
    """Paint the rectangles black; visible keypoints under them become v=1, boxes and coordinates are kept."""
    image = sample.image.copy()
    for x0, y0, x1, y1 in rects:
        image[max(y0, 0) : max(y1, 0), max(x0, 0) : max(x1, 0)] = 0
    instances = []
    for inst in sample.instances:
        vis = inst.visibility.copy()
        vis[(vis == VIS_VISIBLE) & covered(inst.keypoints, rects)] = VIS_PARTLY_OCCLUDED
        instances.append(Instance(inst.bbox_xyxy, inst.keypoints, vis, inst.area_px))
    return Sample(image, tuple(instances), sample.file_name)

"""Synthetic labelled images with a uniquely coloured mark at every keypoint, for tests and previews."""

from __future__ import annotations

import itertools

import cv2
import numpy as np

from perception.data.sample import Instance, Sample
from perception.keypoints import NUM_KEYPOINTS

MARK_LEVELS = (0, 85, 170, 255)
# Every RGB combination of the levels except the greys, so no mark resembles the background or border.
PALETTE: tuple[tuple[int, int, int], ...] = tuple(
    (r, g, b) for r, g, b in itertools.product(MARK_LEVELS, repeat=3) if len({r, g, b}) > 1
)
BACKGROUND_LEVEL = 40


def mark_colour(index: int) -> tuple[int, int, int]:
    """The RGB colour of mark number `index`."""
    if not 0 <= index < len(PALETTE):
        raise ValueError(f"index={index}: only {len(PALETTE)} mark colours exist")
    return PALETTE[index]


def marked_image(width: int, height: int, points: np.ndarray, radius_px: int = 3, first_colour: int = 0) -> np.ndarray:
    """A grey RGB image with a filled disc of colour first_colour + i at integer-rounded points[i]."""
    image = np.full((height, width, 3), BACKGROUND_LEVEL, dtype=np.uint8)
    for i, (u, v) in enumerate(np.asarray(points, dtype=np.float64)):
        cv2.circle(image, (int(round(u)), int(round(v))), radius_px, mark_colour(first_colour + i), thickness=-1)
    return image


def random_shoot(
    rng: np.random.Generator, width: int, height: int, margin_px: float, min_separation_px: float = 0.0
) -> Instance:
    """A fully visible shoot with integer keypoints at least margin_px inside the image, boxed with 4 px padding.

    Keypoints are redrawn until every pair is at least min_separation_px apart (at most 1000 tries each).
    """
    low, high = [margin_px, margin_px], [width - 1 - margin_px, height - 1 - margin_px]
    kpts: list[np.ndarray] = []
    for _ in range(1000 * NUM_KEYPOINTS):
        p = np.round(rng.uniform(low, high))
        if all(np.linalg.norm(p - q) >= min_separation_px for q in kpts):
            kpts.append(p)
            if len(kpts) == NUM_KEYPOINTS:
                break
    if len(kpts) < NUM_KEYPOINTS:
        raise ValueError(f"min_separation_px={min_separation_px}: cannot place {NUM_KEYPOINTS} keypoints")
    points = np.array(kpts)
    box = np.concatenate([points.min(axis=0) - 4, points.max(axis=0) + 4])
    return Instance(box, points, np.full(NUM_KEYPOINTS, 2))


def marked_sample(
    rng: np.random.Generator, width: int, height: int, n_instances: int = 1, margin_px: float = 8.0,
    first_colour: int = 0, file_name: str = "marked", radius_px: int = 3, min_separation_px: float = 0.0,
) -> Sample:
    """A sample of random shoots whose keypoints are drawn as marks of consecutive palette colours."""
    instances = tuple(random_shoot(rng, width, height, margin_px, min_separation_px) for _ in range(n_instances))
    points = np.concatenate([i.keypoints for i in instances]) if instances else np.zeros((0, 2))
    image = marked_image(width, height, points, radius_px=radius_px, first_colour=first_colour)
    return Sample(image, instances, file_name)


def find_mark(
    image: np.ndarray, colour: tuple[int, int, int], near: np.ndarray, search_px: int = 8, tolerance: int = 30
) -> tuple[np.ndarray | None, int]:
    """Centroid (u, v) and pixel count of the pixels within `tolerance` of `colour` in a window around `near`."""
    h, w = image.shape[:2]
    u, v = int(round(near[0])), int(round(near[1]))
    x0, x1 = max(u - search_px, 0), min(u + search_px + 1, w)
    y0, y1 = max(v - search_px, 0), min(v + search_px + 1, h)
    if x1 <= x0 or y1 <= y0:
        return None, 0
    window = image[y0:y1, x0:x1].astype(np.int16)
    match = np.all(np.abs(window - np.array(colour, dtype=np.int16)) <= tolerance, axis=2)
    ys, xs = np.nonzero(match)
    if xs.size == 0:
        return None, 0
    return np.array([xs.mean() + x0, ys.mean() + y0]), int(xs.size)

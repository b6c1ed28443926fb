"""Preview grid: augmented samples with boxes, keypoints and skeletons drawn, written as one PNG."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from perception.data.atomic import write_image_atomic
from perception.data.augment import AugmentConfig, augment
from perception.data.errors import DatasetError
from perception.data.sample import Sample
from perception.keypoints import NUM_KEYPOINTS, SKELETON

BOX_COLOUR = (255, 255, 0)
SKELETON_COLOUR = (255, 255, 255)
# One RGB colour per keypoint (bud tip red ... pick point magenta).
KEYPOINT_COLOURS: tuple[tuple[int, int, int], ...] = (
    (255, 0, 0), (255, 128, 0), (255, 255, 0), (0, 255, 0), (0, 255, 255), (0, 128, 255), (128, 0, 255), (255, 0, 255),
)


def draw_instances(sample: Sample, radius_px: int = 3) -> np.ndarray:
    """A copy of the image with every box, skeleton edge (both ends labelled) and keypoint drawn.

    Visible keypoints (v=2) are filled discs, labelled-but-hidden ones (v=1) rings; v=0 are not drawn.
    """
    image = sample.image.copy()
    for inst in sample.instances:
        x0, y0, x1, y1 = (int(round(v)) for v in inst.bbox_xyxy)
        cv2.rectangle(image, (x0, y0), (x1, y1), BOX_COLOUR, 1)
        pts = [(int(round(u)), int(round(v))) for u, v in inst.keypoints]
        for a, b in SKELETON:
            if inst.visibility[a] > 0 and inst.visibility[b] > 0:
                cv2.line(image, pts[a], pts[b], SKELETON_COLOUR, 1, cv2.LINE_AA)
        for j in range(NUM_KEYPOINTS):
            if inst.visibility[j] > 0:
                thickness = -1 if inst.visibility[j] == 2 else 1
                cv2.circle(image, pts[j], radius_px, KEYPOINT_COLOURS[j], thickness, cv2.LINE_AA)
    return image


def _tile(image: np.ndarray, tile_w: int, tile_h: int) -> np.ndarray:
    """The image scaled to fit a tile_w x tile_h tile, centred on black."""
    h, w = image.shape[:2]
    r = min(tile_w / w, tile_h / h)
    nw, nh = max(1, int(round(w * r))), max(1, int(round(h * r)))
    tile = np.zeros((tile_h, tile_w, 3), dtype=np.uint8)
    x, y = (tile_w - nw) // 2, (tile_h - nh) // 2
    tile[y : y + nh, x : x + nw] = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA)
    return tile


def preview_grid(
    samples: Sequence[Sample], config: AugmentConfig, seed: int, out_png: str | Path, n: int = 16, tile_px: int = 320
) -> Path:
    """Augment n samples (cycling through `samples`, which also feed the mosaic) and write them as a PNG grid."""
    if not samples:
        raise DatasetError("preview_grid needs at least one sample")
    if n < 1:
        raise DatasetError(f"n={n!r}: must be >= 1")
    rng = np.random.default_rng(seed)
    first = samples[0]
    tile_w, tile_h = tile_px, max(1, int(round(tile_px * first.height / first.width)))
    tiles = [_tile(draw_instances(augment(samples[k % len(samples)], config, rng, samples)), tile_w, tile_h)
             for k in range(n)]
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    grid = np.zeros((rows * tile_h, cols * tile_w, 3), dtype=np.uint8)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, cols)
        grid[r * tile_h : (r + 1) * tile_h, c * tile_w : (c + 1) * tile_w] = tile
    out = Path(out_png)
    write_image_atomic(out, grid)
    return out

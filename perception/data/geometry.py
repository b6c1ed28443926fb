"""Label-synchronised geometric transforms: boxes, keypoints and visibility follow the pixels.

Coordinates use the pixel-centre convention of docs/recording-format.md, which is also the one
cv2.warpAffine and cv2.resize use, so one 3x3 matrix moves pixels and labels alike. An image of
W x H pixels covers [-0.5, W - 0.5] x [-0.5, H - 0.5].
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perception.data.sample import Instance, Sample
from perception.keypoints import FLIP_IDX

BORDER_VALUE = (114, 114, 114)  # Ultralytics' grey fill for pixels a transform leaves uncovered


@dataclass(frozen=True)
class BoxFilter:
    """When a transformed, clipped box still counts as a shoot."""

    min_box_side_px: float = 2.0
    min_area_kept_fraction: float = 0.1


def image_extent(width: int, height: int) -> tuple[float, float, float, float]:
    """The area an image covers, (x_min, y_min, x_max, y_max), in pixel-centre coordinates."""
    return (-0.5, -0.5, width - 0.5, height - 0.5)


def inside_extent(points: np.ndarray, width: int, height: int, tol_px: float = 1e-6) -> np.ndarray:
    """Boolean mask of the (N, 2) points that lie in the image."""
    x0, y0, x1, y1 = image_extent(width, height)
    x, y = points[:, 0], points[:, 1]
    return (x >= x0 - tol_px) & (x <= x1 + tol_px) & (y >= y0 - tol_px) & (y <= y1 + tol_px)


def apply_matrix(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Map (N, 2) points through a 3x3 affine matrix."""
    return points @ matrix[:2, :2].T + matrix[:2, 2]


def box_corners(bbox_xyxy: np.ndarray) -> np.ndarray:
    """The four corners (4, 2) of an axis-aligned box."""
    x0, y0, x1, y1 = bbox_xyxy
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def transform_instance(
    inst: Instance,
    matrix: np.ndarray,
    window: tuple[float, float, float, float],
    box_filter: BoxFilter,
    permutation: tuple[int, ...] | None = None,
) -> Instance | None:
    """Move one instance through `matrix` and clip it to `window`; None if its box degenerates.

    Keypoints that leave the window get visibility 0 and coordinates (0, 0); the box is the
    bounding box of its transformed corners, clipped to the window; `permutation` reorders
    keypoints (a mirror maps keypoint i to FLIP_IDX[i]). The area is kept (scaled by the
    matrix's determinant) unless the box was clipped. A box narrower than box_filter's minimum
    side, or clipped to less than its minimum kept fraction of the area, is dropped.
    """
    moved = transform_in_window((inst,), matrix, window, box_filter, permutation)
    return moved[0] if moved else None


def transform_in_window(
    instances: tuple[Instance, ...],
    matrix: np.ndarray,
    window: tuple[float, float, float, float],
    box_filter: BoxFilter,
    permutation: tuple[int, ...] | None = None,
) -> tuple[Instance, ...]:
    """`transform_instance` applied to every instance at once (the same arithmetic, vectorised); degenerate ones dropped."""
    if not instances:
        return ()
    n = len(instances)
    kpts = apply_matrix(np.concatenate([i.keypoints for i in instances]), matrix).reshape(n, -1, 2)
    vis = np.stack([i.visibility for i in instances]).copy()
    if permutation is not None:
        kpts, vis = kpts[:, list(permutation)], vis[:, list(permutation)]
    wx0, wy0, wx1, wy1 = window
    inside = (kpts[..., 0] >= wx0) & (kpts[..., 0] <= wx1) & (kpts[..., 1] >= wy0) & (kpts[..., 1] <= wy1)
    vis[~inside] = 0
    kpts[~inside] = 0.0
    corners = apply_matrix(np.concatenate([box_corners(i.bbox_xyxy) for i in instances]), matrix).reshape(n, 4, 2)
    raw = np.concatenate([corners.min(axis=1), corners.max(axis=1)], axis=1)
    box = np.stack([np.maximum(raw[:, 0], wx0), np.maximum(raw[:, 1], wy0),
                    np.minimum(raw[:, 2], wx1), np.minimum(raw[:, 3], wy1)], axis=1)
    side_w, side_h = box[:, 2] - box[:, 0], box[:, 3] - box[:, 1]
    keep = (side_w >= box_filter.min_box_side_px) & (side_h >= box_filter.min_box_side_px)
    raw_area = (raw[:, 2] - raw[:, 0]) * (raw[:, 3] - raw[:, 1])
    clipped = ~np.isclose(box, raw).all(axis=1)
    keep &= ~(clipped & (side_w * side_h < box_filter.min_area_kept_fraction * raw_area))
    det = abs(float(np.linalg.det(matrix[:2, :2])))
    out = []
    for k in np.flatnonzero(keep):
        area = instances[k].area_px
        area = area * det if area is not None and not clipped[k] else None
        out.append(Instance(box[k], kpts[k], vis[k], area))
    return tuple(out)


def transform_instances(
    instances: tuple[Instance, ...],
    matrix: np.ndarray,
    width: int,
    height: int,
    box_filter: BoxFilter,
    permutation: tuple[int, ...] | None = None,
) -> tuple[Instance, ...]:
    """Move every instance into a width x height image through `matrix`, dropping degenerate ones."""
    return transform_in_window(instances, matrix, image_extent(width, height), box_filter, permutation)


def warp_sample(sample: Sample, matrix: np.ndarray, box_filter: BoxFilter,
                out_wh: tuple[int, int] | None = None) -> Sample:
    """Warp image and labels by a 3x3 affine matrix into an out_wh image (default: the same size)."""
    w, h = out_wh or (sample.width, sample.height)
    image = cv2.warpAffine(
        sample.image, matrix[:2], (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
        borderValue=BORDER_VALUE,
    )
    return Sample(image, transform_instances(sample.instances, matrix, w, h, box_filter), sample.file_name)


def flip_matrix(width: int) -> np.ndarray:
    """The 3x3 matrix of a horizontal mirror: u -> W - 1 - u."""
    return np.array([[-1.0, 0.0, width - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def flip_sample(sample: Sample, box_filter: BoxFilter) -> Sample:
    """Mirror image and labels left-right, renaming keypoints by FLIP_IDX."""
    w, h = sample.width, sample.height
    instances = transform_instances(sample.instances, flip_matrix(w), w, h, box_filter, FLIP_IDX)
    return Sample(np.ascontiguousarray(sample.image[:, ::-1]), instances, sample.file_name)


def resize_matrix(width: int, height: int, new_width: int, new_height: int) -> np.ndarray:
    """The 3x3 matrix cv2.resize applies: u -> (u + 0.5) * sx - 0.5."""
    sx, sy = new_width / width, new_height / height
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def resize_sample(sample: Sample, new_width: int, new_height: int, box_filter: BoxFilter) -> Sample:
    """Resize image and labels to new_width x new_height."""
    w, h = sample.width, sample.height
    if (new_width, new_height) == (w, h):
        return sample
    interp = cv2.INTER_AREA if new_width < w and new_height < h else cv2.INTER_LINEAR
    image = cv2.resize(sample.image, (new_width, new_height), interpolation=interp)
    matrix = resize_matrix(w, h, new_width, new_height)
    instances = transform_instances(sample.instances, matrix, new_width, new_height, box_filter)
    return Sample(image, instances, sample.file_name)


def translation(dx: float, dy: float) -> np.ndarray:
    """The 3x3 matrix of a shift by (dx, dy) pixels."""
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def rotation_about(angle_degrees: float, scale: float, cx: float, cy: float) -> np.ndarray:
    """The 3x3 matrix rotating counter-clockwise on screen by `angle_degrees` and scaling about (cx, cy)."""
    m = np.eye(3)
    m[:2] = cv2.getRotationMatrix2D((cx, cy), angle_degrees, scale)
    return m


def affine_matrix(
    width: int, height: int, angle_degrees: float, scale: float, shear_x_degrees: float, shear_y_degrees: float,
    translate_x_px: float, translate_y_px: float, out_wh: tuple[int, int] | None = None,
) -> np.ndarray:
    """Ultralytics' random-affine composition: rotate+scale and shear about the centre, then shift.

    The source image's centre goes to the centre of the output (out_wh, default the source size) plus
    the shift; with a mosaic canvas twice the output size this is the reference's crop of the canvas.
    """
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    ow, oh = out_wh or (width, height)
    shear = np.eye(3)
    shear[0, 1] = np.tan(np.radians(shear_x_degrees))
    shear[1, 0] = np.tan(np.radians(shear_y_degrees))
    centred = translation((ow - 1) / 2.0 + translate_x_px, (oh - 1) / 2.0 + translate_y_px) @ shear
    return centred @ rotation_about(angle_degrees, scale, 0.0, 0.0) @ translation(-cx, -cy)


def mosaic_samples(samples: tuple[Sample, Sample, Sample, Sample], cx: int, cy: int, box_filter: BoxFilter,
                   canvas_wh: tuple[int, int] | None = None) -> Sample:
    """Tile four whole samples around the split point (cx, cy) of a canvas (the size of the first by default).

    Sample 0 puts its bottom-right corner on the split point (it fills the top-left quadrant), 1 its
    bottom-left corner (top-right), 2 its top-right corner (bottom-left) and 3 its top-left corner
    (bottom-right): Ultralytics' layout, without rescaling. On a canvas twice the input size (the
    reference trainer's mosaic) every tile shows whole when it fits its quadrant; on a canvas the size of
    one image only the part of each tile inside its quadrant shows. Labels are shifted and clipped to the
    quadrant they land in.
    """
    w, h = canvas_wh or (samples[0].width, samples[0].height)
    canvas = np.full((h, w, 3), BORDER_VALUE, dtype=np.uint8)
    quadrants = ((0, 0, cx, cy), (cx, 0, w, cy), (0, cy, cx, h), (cx, cy, w, h))
    instances: list[Instance] = []
    for index, (s, (qx0, qy0, qx1, qy1)) in enumerate(zip(samples, quadrants)):
        # Offset placing the sample's matching corner on the split point.
        dx = cx - s.width if index in (0, 2) else cx
        dy = cy - s.height if index in (0, 1) else cy
        # Canvas pixels [qx0, qx1) x [qy0, qy1) covered by the shifted sample.
        x0, x1 = max(qx0, dx), min(qx1, dx + s.width)
        y0, y1 = max(qy0, dy), min(qy1, dy + s.height)
        if x1 <= x0 or y1 <= y0:
            continue
        canvas[y0:y1, x0:x1] = s.image[y0 - dy : y1 - dy, x0 - dx : x1 - dx]
        window = (x0 - 0.5, y0 - 0.5, x1 - 0.5, y1 - 0.5)
        instances.extend(transform_in_window(s.instances, translation(dx, dy), window, box_filter))
    return Sample(canvas, tuple(instances), samples[0].file_name)

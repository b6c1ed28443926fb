"""Training data: read a dataset folder (YOLO-pose or COCO layout), augment, letterbox, build (n, 29) targets.

    ds = PoseDataset("runs/ds", "train", imgsz=320, augment=AugmentConfig())
    for images, targets, metas in ds.batches(batch_size=16, rng=np.random.default_rng(0)):
        raw = model(images); loss, items = Loss(model)(raw, targets)

Images are read and decoded once, resized so that their longer side is `imgsz` (with their labels,
through perception.data's resize) and cached in memory, as Ultralytics' RAM cache does. With
`square=True` (training, as the reference trains) augmented images come out `imgsz` x `imgsz`: the
mosaic canvas is twice that and the affine crops it. Otherwise (and always for validation, as the
reference validates) every batch letterboxes to one rectangular input shape: `imgsz` wide (for
landscape images) and the height rounded up to a multiple of 32 (Ultralytics' rect shapes; 320 x 256
for 640 x 480 images).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from perception.data.augment import AugmentConfig
from perception.data.augment import augment as augment_sample
from perception.data.coco import load_coco
from perception.data.errors import DatasetError
from perception.data.geometry import BoxFilter, resize_sample
from perception.data.image_io import read_image
from perception.data.sample import Sample
from perception.data.yolo import load_yolo_labels
from perception.keypoints import NUM_KEYPOINTS
from perception.model.letterbox import Letterbox, letterbox

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
STRIDE = 32
KEEP = BoxFilter(min_box_side_px=1.0, min_area_kept_fraction=0.0)


def read_rgb(path: str | Path) -> np.ndarray:
    """An image file as H x W x 3 uint8 RGB, or DatasetError."""
    return cv2.cvtColor(read_image(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)  # size-checked before decoding


def load_split(root: str | Path, split: str, limit: int | None = None) -> list[Sample]:
    """The Samples of one split at full size: YOLO labels when labels/{split}/ exists, else annotations/{split}.json."""
    root = Path(root)
    image_dir = root / "images" / split
    if not image_dir.is_dir():
        raise DatasetError(f"{image_dir}: no such split folder")
    label_dir = root / "labels" / split
    coco_path = root / "annotations" / f"{split}.json"
    coco = None if label_dir.is_dir() else (load_coco(coco_path) if coco_path.exists() else None)
    if coco is None and not label_dir.is_dir():
        raise DatasetError(f"{root}: neither labels/{split}/ nor annotations/{split}.json")
    paths = sorted(p for p in image_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    samples = []
    for path in paths[:limit]:
        image = read_rgb(path)
        h, w = image.shape[:2]
        if coco is not None:
            instances = coco.get(path.name, ())
        else:
            label = label_dir / f"{path.stem}.txt"
            instances = load_yolo_labels(label, w, h) if label.exists() else ()
        samples.append(Sample(image, instances, path.name))
    return samples


Roots = str | Path | Sequence[str | Path]


def dataset_roots(root: Roots) -> tuple[Path, ...]:
    """One dataset folder or several, as a tuple of paths (a training run may mix datasets)."""
    roots = (root,) if isinstance(root, (str, Path)) else tuple(root)
    if not roots:
        raise DatasetError("no dataset folder given")
    return tuple(Path(r) for r in roots)


def load_splits(roots: Roots, split: str, limit: int | None = None) -> list[Sample]:
    """`load_split` of each folder, concatenated in the order given (`limit` applies per folder)."""
    return [s for r in dataset_roots(roots) for s in load_split(r, split, limit)]


def input_shape(width: int, height: int, imgsz: int) -> tuple[int, int]:
    """(h, w) network input for an image: longer side imgsz, shorter side up to a multiple of 32."""
    r = imgsz / max(width, height)
    h = math.ceil(height * r / STRIDE) * STRIDE
    w = math.ceil(width * r / STRIDE) * STRIDE
    return min(h, math.ceil(imgsz / STRIDE) * STRIDE), min(w, math.ceil(imgsz / STRIDE) * STRIDE)


def targets_tensor(sample: Sample, lb: Letterbox) -> torch.Tensor:
    """(n, 29) class, box xyxy, 8 x (x, y, v) in input pixels; v=0 keypoints are zeros."""
    rows = []
    for inst in sample.instances:
        box = lb.boxes_to_input(inst.bbox_xyxy.astype(np.float32))
        kpt = lb.points_to_input(inst.keypoints.astype(np.float32))
        vis = inst.visibility.astype(np.float32)
        kpt = np.where(vis[:, None] > 0, kpt, 0.0)
        rows.append(np.concatenate([[0.0], box, np.concatenate([kpt, vis[:, None]], 1).ravel()]))
    if not rows:
        return torch.zeros((0, 5 + 3 * NUM_KEYPOINTS))
    return torch.from_numpy(np.asarray(rows, dtype=np.float32))


def resized_size(width: int, height: int, imgsz: int) -> tuple[int, int]:
    """(w, h) of an image scaled so its longer side is imgsz."""
    r = imgsz / max(width, height)
    return max(1, round(width * r)), max(1, round(height * r))


def prepare_image(rgb: np.ndarray, imgsz: int) -> tuple[np.ndarray, Letterbox]:
    """Resize (INTER_AREA when shrinking, as the training cache does) and letterbox to the rect input shape.

    The returned Letterbox maps original pixels to input pixels (the resize's half-pixel shift folded into pad).
    """
    h, w = rgb.shape[:2]
    nw, nh = resized_size(w, h, imgsz)
    if (nw, nh) != (w, h):
        interp = cv2.INTER_AREA if nw < w else cv2.INTER_LINEAR
        rgb = cv2.resize(rgb, (nw, nh), interpolation=interp)
    image, lb = letterbox(rgb, input_shape(w, h, imgsz), scaleup=False)
    r = nw / w
    pad = (lb.pad[0] + 0.5 * r - 0.5, lb.pad[1] + 0.5 * r - 0.5)
    return image, Letterbox(r, pad, (h, w), lb.new_shape)


def to_tensor(images: list[np.ndarray]) -> torch.Tensor:
    """RGB uint8 (H, W, 3) images of one shape -> float (bs, 3, H, W) in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(np.stack(images).transpose(0, 3, 1, 2))).float().div_(255.0)


@dataclass
class Meta:
    """Per image of a batch: its name, letterbox and original-size labels (for validation)."""

    file_name: str
    letterbox: Letterbox
    sample: Sample


class PoseDataset:
    """One split of a dataset folder (or of several, concatenated), cached at training size."""

    def __init__(self, root: Roots, split: str, imgsz: int = 640, augment: AugmentConfig | None = None,
                 limit: int | None = None, square: bool = False) -> None:
        """Read and cache the split; `augment` None means a validation set (originals kept for `val_items`).

        `root` may be a sequence of dataset folders: their splits are concatenated (the mosaic draws from all).
        `square` makes the training batches imgsz x imgsz (validation batches stay rect).
        """
        self.roots = dataset_roots(root)
        self.root, self.split, self.imgsz = self.roots[0], split, imgsz
        self.augment = augment
        originals = load_splits(self.roots, split, limit)
        self.originals = originals if augment is None else None
        self.samples = [resize_sample(s, *resized_size(s.width, s.height, imgsz), KEEP) for s in originals]
        w, h = (originals[0].width, originals[0].height) if originals else (imgsz, imgsz)
        self.shape = (imgsz, imgsz) if square else input_shape(w, h, imgsz)
        self.square = square

    def __len__(self) -> int:
        return len(self.samples)

    def item(self, index: int, rng: np.random.Generator | None, augment: AugmentConfig | None) -> tuple:
        """(letterboxed RGB, targets (n, 29), Meta) of one cached sample, augmented when `augment`."""
        s = self.samples[index]
        if augment is not None:
            if rng is None:
                raise ValueError("augmenting a training sample needs an rng (the epoch's stream)")
            out_wh = (self.shape[1], self.shape[0]) if self.square else None
            s = augment_sample(s, augment, rng, self.samples, out_wh)
        image, lb = letterbox(s.image, self.shape, scaleup=False)
        return image, targets_tensor(s, lb), Meta(s.file_name, lb, s)

    def val_batches(self, batch_size: int) -> Iterator[tuple[torch.Tensor, list[torch.Tensor], list[Meta]]]:
        """Unaugmented batches of the original images (prepare_image), metas holding original-size labels."""
        if self.originals is None:
            raise DatasetError("val_batches needs a dataset built with augment=None")
        for start in range(0, len(self.originals), batch_size):
            chunk = self.originals[start:start + batch_size]
            prepared = [prepare_image(s.image, self.imgsz) for s in chunk]
            yield (to_tensor([p[0] for p in prepared]), [targets_tensor(s, p[1]) for s, p in zip(chunk, prepared)],
                   [Meta(s.file_name, p[1], s) for s, p in zip(chunk, prepared)])

    def batches(self, batch_size: int, rng: np.random.Generator | None = None, shuffle: bool = True,
                augment: AugmentConfig | None | bool = True) -> Iterator[tuple[torch.Tensor, list[torch.Tensor], list[Meta]]]:
        """Yield (images (bs, 3, H, W), targets per image, metas); the last batch may be short."""
        order = np.arange(len(self))
        if shuffle:
            order = (rng or np.random.default_rng(0)).permutation(len(self))
        config = self.augment if augment is True else (augment or None)
        for start in range(0, len(order), batch_size):
            items = [self.item(int(i), rng, config) for i in order[start:start + batch_size]]
            yield to_tensor([it[0] for it in items]), [it[1] for it in items], [it[2] for it in items]

"""DatasetWriter: Samples in, COCO keypoints JSON and YOLO-pose labels out, from the same labels."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perception.data.atomic import partial_dir, swap_in, write_image_atomic, write_text_atomic
from perception.data.coco import coco_document, coco_json_text
from perception.data.errors import DatasetError
from perception.data.geometry import BoxFilter, inside_extent, resize_sample
from perception.data.sample import Instance, Sample
from perception.data.splits import SPLITS, SplitConfig, assign_splits
from perception.data.summary import summarize
from perception.data.yolo import dataset_yaml_text, yolo_label_text
from perception.errors import ConfigError

SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,199}$")
IMAGE_FORMATS = ("png", "jpg")
OUTPUT_NAMES = ("images", "labels", "annotations", "dataset.yaml", "summary.json", ".staging")
STAGING = ".staging"
KEEP_ALL_BOXES = BoxFilter(min_box_side_px=0.0, min_area_kept_fraction=0.0)


@dataclass(frozen=True)
class _Record:
    """One staged image: its stored name, size and labels."""

    file_name: str
    width: int
    height: int
    instances: tuple[Instance, ...]


def export_labels(sample: Sample) -> tuple[Instance, ...]:
    """The sample's labels as both formats store them, or DatasetError naming the bad instance.

    Labelled keypoints (v > 0) must lie in the image; they and the boxes are clamped to
    [0, W] x [0, H] (at most half a pixel at the top/left edge), and v=0 keypoints are zeroed.
    """
    w, h = sample.width, sample.height
    out = []
    for k, inst in enumerate(sample.instances):
        where = f"sample {sample.file_name!r} instance {k}"
        labelled = inst.visibility > 0
        outside = labelled & ~inside_extent(inst.keypoints, w, h)
        if outside.any():
            j = int(np.flatnonzero(outside)[0])
            raise DatasetError(
                f"{where}: keypoint {j} at {inst.keypoints[j].tolist()} has visibility {int(inst.visibility[j])} "
                f"but lies outside the {w}x{h} image (use visibility 0)"
            )
        kpts = np.where(labelled[:, None], np.clip(inst.keypoints, 0.0, [w, h]), 0.0)
        box = np.clip(inst.bbox_xyxy, 0.0, [w, h, w, h])
        if box[2] - box[0] <= 0 or box[3] - box[1] <= 0:
            raise DatasetError(f"{where}: bbox_xyxy={inst.bbox_xyxy.tolist()} is empty inside the {w}x{h} image")
        out.append(Instance(box, kpts, inst.visibility, inst.area_px))
    return tuple(out)


def image_stem(file_name: str) -> str:
    """The name without an image extension (.png, .jpg, .jpeg); other dots are kept."""
    path = Path(file_name)
    return path.stem if path.suffix.lower() in (".png", ".jpg", ".jpeg") else file_name


def fitted_size(width: int, height: int, imgsz: int) -> tuple[int, int]:
    """The size whose longer side is `imgsz`, keeping the aspect ratio (as Ultralytics' loader does)."""
    r = imgsz / max(width, height)
    return min(math.ceil(width * r), imgsz), min(math.ceil(height * r), imgsz)


class DatasetWriter:
    """Write Samples as a COCO-keypoints + YOLO-pose dataset folder; `close()` assigns splits and returns the summary.

    Layout: images/{split}/NAME.png, labels/{split}/NAME.txt, annotations/{split}.json,
    dataset.yaml and summary.json under `out_dir` (docs/dataset-format.md). `imgsz` resizes each
    image (and its labels) so its longer side is `imgsz` pixels; None keeps the size. Images are
    staged as they arrive and moved into their split folders on close, so memory holds labels only.
    """

    def __init__(
        self,
        out_dir: str | Path,
        imgsz: int | None = None,
        splits: SplitConfig = SplitConfig(),
        *,
        image_format: str = "png",
        overwrite: bool = False,
    ) -> None:
        """Check the arguments and prepare `out_dir` (existing outputs need overwrite=True)."""
        if imgsz is not None and (not isinstance(imgsz, int) or isinstance(imgsz, bool) or imgsz < 1):
            raise ConfigError("imgsz", imgsz, "must be a positive integer or None")
        if image_format not in IMAGE_FORMATS:
            raise ConfigError("image_format", image_format, f"must be one of {IMAGE_FORMATS}")
        if not isinstance(splits, SplitConfig):
            raise ConfigError("splits", splits, "must be a SplitConfig")
        self.out_dir = Path(out_dir)
        self.imgsz = imgsz
        self.splits = splits
        self.image_format = image_format
        self._records: list[_Record] = []
        self._stems: set[str] = set()
        self._closed = False
        self.summary: dict | None = None
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise DatasetError(f"{self.out_dir} exists and is not a folder")
        existing = [n for n in OUTPUT_NAMES if (self.out_dir / n).exists() or (self.out_dir / n).is_symlink()]
        if existing and not overwrite:
            raise DatasetError(f"{self.out_dir} already holds dataset outputs {existing}; pass overwrite=True "
                               "(teasim: --overwrite) to replace them")
        # The new dataset is built in a sibling folder and swapped in by close(): until then (and after any
        # error or interrupt) out_dir holds exactly what it held before.
        self._build = partial_dir(self.out_dir)
        (self._build / STAGING).mkdir()

    def __enter__(self) -> DatasetWriter:
        """Use as a context manager: close on success, discard the staging folder on error."""
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        """Close the writer, or remove staged images if the block raised."""
        if exc_type is None:
            self.close()
        elif not self._closed:
            self._closed = True
            shutil.rmtree(self._build, ignore_errors=True)

    def add(self, sample: Sample) -> None:
        """Validate, resize and stage one sample; its file name (without extension) must be unique."""
        if self._closed:
            raise DatasetError("DatasetWriter is closed")
        if not isinstance(sample, Sample):
            raise DatasetError(f"expected a Sample, got {type(sample).__name__}")
        stem = image_stem(sample.file_name)
        if not SAFE_NAME.match(sample.file_name) or not stem:
            raise DatasetError(f"file_name={sample.file_name!r}: use letters, digits, '.', '_' and '-' only")
        if stem in self._stems:
            raise DatasetError(f"file_name={sample.file_name!r}: a sample named {stem!r} was already added")
        sample = Sample(sample.image, export_labels(sample), sample.file_name)
        if self.imgsz is not None:
            sample = resize_sample(sample, *fitted_size(sample.width, sample.height, self.imgsz), KEEP_ALL_BOXES)
            sample = Sample(sample.image, export_labels(sample), sample.file_name)
        name = f"{stem}.{self.image_format}"
        write_image_atomic(self._build / STAGING / name, sample.image)
        self._stems.add(stem)
        self._records.append(_Record(name, sample.width, sample.height, sample.instances))

    def add_file(self, name: str, text: str) -> None:
        """Write a side file (e.g. render_config.json) into the dataset; it lands with the rest on close."""
        if self._closed:
            raise DatasetError("DatasetWriter is closed")
        if not SAFE_NAME.match(name) or name in OUTPUT_NAMES:
            raise DatasetError(f"side file name {name!r}: use a plain file name that is not a dataset output")
        write_text_atomic(self._build / name, text)

    def close(self) -> dict:
        """Assign splits, move images into place, write labels, COCO files, dataset.yaml and summary.json,
        then swap the finished dataset in for out_dir's old outputs."""
        if self._closed:
            raise DatasetError("DatasetWriter is already closed")
        self._closed = True
        try:
            summary = self._write_all(self._build)
            swap_in(self._build, self.out_dir, keep=lambda name: name not in OUTPUT_NAMES)
        except BaseException:
            shutil.rmtree(self._build, ignore_errors=True)
            raise
        self.summary = summary
        return summary

    def _write_all(self, root: Path) -> dict:
        """Everything but the swap, into `root`."""
        assignment = assign_splits(len(self._records), self.splits)
        per_split: dict[str, list[_Record]] = {s: [] for s in SPLITS}
        for record, split in zip(self._records, assignment):
            per_split[split].append(record)
        for split in SPLITS:
            (root / "images" / split).mkdir(parents=True, exist_ok=True)
            (root / "labels" / split).mkdir(parents=True, exist_ok=True)
            for r in per_split[split]:
                os.replace(root / STAGING / r.file_name, root / "images" / split / r.file_name)
                label_path = root / "labels" / split / f"{Path(r.file_name).stem}.txt"
                write_text_atomic(label_path, yolo_label_text(r.instances, r.width, r.height))
            doc = coco_document([(r.file_name, r.width, r.height, r.instances) for r in per_split[split]])
            write_text_atomic(root / "annotations" / f"{split}.json", coco_json_text(doc))
        write_text_atomic(root / "dataset.yaml", dataset_yaml_text(self.out_dir))
        summary = summarize({s: [r.instances for r in per_split[s]] for s in SPLITS})
        write_text_atomic(root / "summary.json", json.dumps(summary, indent=1) + "\n")
        (root / STAGING).rmdir()
        return summary


def write_dataset(
    samples: Iterable[Sample],
    out_dir: str | Path,
    imgsz: int | None = None,
    splits: SplitConfig = SplitConfig(),
    *,
    image_format: str = "png",
    overwrite: bool = False,
) -> dict:
    """Write every sample with one DatasetWriter and return the summary."""
    with DatasetWriter(out_dir, imgsz, splits, image_format=image_format, overwrite=overwrite) as writer:
        for sample in samples:
            writer.add(sample)
    assert writer.summary is not None  # close() (the with block's exit) wrote it
    return writer.summary

"""COCO keypoints JSON: one file per split, written from Samples and read back to Instances."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from perception.data.errors import DatasetError
from perception.data.sample import Instance
from perception.keypoints import KEYPOINT_NAMES, NUM_KEYPOINTS, SKELETON

CATEGORY_ID = 1
CATEGORY_NAME = "tea_shoot"
COORD_DECIMALS = 3


def coco_category() -> dict:
    """The single tea_shoot category with its keypoint names and 1-based skeleton."""
    return {
        "id": CATEGORY_ID,
        "name": CATEGORY_NAME,
        "supercategory": "tea",
        "keypoints": list(KEYPOINT_NAMES),
        "skeleton": [[a + 1, b + 1] for a, b in SKELETON],
    }


def _round(x: float) -> float:
    """A coordinate rounded for the JSON file (0.001 px)."""
    return round(float(x), COORD_DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0


def coco_annotation(inst: Instance, annotation_id: int, image_id: int) -> dict:
    """The COCO annotation of one instance; v=0 keypoints are written as 0, 0, 0."""
    x0, y0, x1, y1 = (_round(v) for v in inst.bbox_xyxy)
    w, h = _round(x1 - x0), _round(y1 - y0)
    flat: list[float | int] = []
    for (u, v), vis in zip(inst.keypoints, inst.visibility):
        flat.extend([_round(u), _round(v), int(vis)] if vis > 0 else [0, 0, 0])
    area = inst.area_px if inst.area_px is not None else w * h
    return {
        "id": annotation_id,
        "image_id": image_id,
        "category_id": CATEGORY_ID,
        "bbox": [x0, y0, w, h],
        "area": _round(area),
        "iscrowd": 0,
        "keypoints": flat,
        "num_keypoints": int(np.count_nonzero(inst.visibility)),
    }


def coco_document(images: list[tuple[str, int, int, tuple[Instance, ...]]]) -> dict:
    """A COCO keypoints document from (file_name, width, height, instances) per image, ids from 1."""
    doc_images: list[dict] = []
    annotations: list[dict] = []
    for image_id, (file_name, width, height, instances) in enumerate(images, start=1):
        doc_images.append({"id": image_id, "file_name": file_name, "width": width, "height": height})
        for inst in instances:
            annotations.append(coco_annotation(inst, len(annotations) + 1, image_id))
    return {
        "info": {"description": "teasim tea-shoot keypoints", "version": "1"},
        "licenses": [],
        "images": doc_images,
        "annotations": annotations,
        "categories": [coco_category()],
    }


def coco_json_text(doc: dict) -> str:
    """The document as stable, indented JSON text."""
    return json.dumps(doc, indent=1, sort_keys=False) + "\n"


def _instance_from_annotation(ann: dict, where: str) -> Instance:
    """The Instance an annotation describes."""
    try:
        x, y, w, h = (float(v) for v in ann["bbox"])
        flat = np.asarray(ann["keypoints"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise DatasetError(f"{where}: bad bbox or keypoints ({exc!r})") from None
    if flat.shape != (3 * NUM_KEYPOINTS,):
        raise DatasetError(f"{where}: keypoints has {flat.size} values, expected {3 * NUM_KEYPOINTS}")
    if not (np.isfinite([x, y, w, h]).all() and np.isfinite(flat).all()):
        raise DatasetError(f"{where}: non-finite bbox or keypoint value")
    if w < 0 or h < 0:
        raise DatasetError(f"{where}: bbox width and height must be >= 0, got {w:g} x {h:g}")
    triples = flat.reshape(NUM_KEYPOINTS, 3)
    area = ann.get("area")
    box_area = w * h
    return Instance(
        np.array([x, y, x + w, y + h]),
        triples[:, :2],
        triples[:, 2],
        None if area is None or np.isclose(area, box_area, atol=10.0 ** -COORD_DECIMALS) else float(area),
    )


def load_coco(path: str | Path) -> dict[str, tuple[Instance, ...]]:
    """Read a COCO keypoints file: instances per image file_name, in the file's image order."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        images = {int(im["id"]): str(im["file_name"]) for im in doc["images"]}
        annotations = doc["annotations"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DatasetError(f"{path}: not a readable COCO file ({exc!r})") from None
    result: dict[str, list[Instance]] = {name: [] for name in images.values()}
    for k, ann in enumerate(annotations):
        where = f"{path}: annotation {k}"
        image_id = ann.get("image_id") if isinstance(ann, dict) else None
        if image_id not in images:
            raise DatasetError(f"{where}: image_id={image_id!r} is not among the images")
        result[images[image_id]].append(_instance_from_annotation(ann, where))
    return {name: tuple(insts) for name, insts in result.items()}

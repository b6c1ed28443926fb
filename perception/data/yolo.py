"""YOLO-pose labels as Ultralytics reads them: one text line per shoot, coordinates normalised to [0, 1]."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from perception.data.errors import DatasetError
from perception.data.sample import Instance
from perception.data.splits import SPLITS
from perception.keypoints import FLIP_IDX, NUM_KEYPOINTS

CLASS_ID = 0
CLASS_NAME = "tea_shoot"
COLUMNS = 5 + 3 * NUM_KEYPOINTS


def _norm(value: float, size: int) -> str:
    """A coordinate divided by the image side, clamped to [0, 1], with 6 decimals."""
    return f"{min(max(value / size, 0.0), 1.0):.6f}"


def yolo_label_line(inst: Instance, width: int, height: int) -> str:
    """`0 cx cy w h` and 8 x `x y v`, normalised by the image size; v=0 points as `0 0 0`."""
    x0, y0, x1, y1 = inst.bbox_xyxy
    fields = [str(CLASS_ID), _norm((x0 + x1) / 2, width), _norm((y0 + y1) / 2, height),
              _norm(x1 - x0, width), _norm(y1 - y0, height)]
    for (u, v), vis in zip(inst.keypoints, inst.visibility):
        fields.extend([_norm(u, width), _norm(v, height), str(int(vis))] if vis > 0 else ["0", "0", "0"])
    return " ".join(fields)


def yolo_label_text(instances: tuple[Instance, ...], width: int, height: int) -> str:
    """The whole label file of one image (empty for an image without shoots)."""
    return "".join(yolo_label_line(i, width, height) + "\n" for i in instances)


def dataset_yaml_text(root: Path) -> str:
    """Ultralytics' dataset.yaml for a dataset folder (absolute `path`: Ultralytics resolves a relative one elsewhere)."""
    lines = [
        "# teasim tea-shoot keypoints (YOLO-pose); see docs/dataset-format.md",
        f"path: {json.dumps(str(Path(root).resolve()))}",
        *(f"{split}: images/{split}" for split in SPLITS),
        f"kpt_shape: [{NUM_KEYPOINTS}, 3]",
        f"flip_idx: [{', '.join(str(i) for i in FLIP_IDX)}]",
        "names:",
        f"  {CLASS_ID}: {CLASS_NAME}",
    ]
    return "\n".join(lines) + "\n"


def parse_yolo_line(line: str, width: int, height: int, where: str) -> Instance:
    """The Instance one label line describes, in pixels."""
    try:
        values = np.array([float(v) for v in line.split()])
    except ValueError:
        raise DatasetError(f"{where}: non-numeric value in {line!r}") from None
    if values.size != COLUMNS:
        raise DatasetError(f"{where}: {values.size} columns, expected {COLUMNS}")
    if values[0] != CLASS_ID:
        raise DatasetError(f"{where}: class {values[0]:g}, expected {CLASS_ID}")
    if not np.isfinite(values).all():
        raise DatasetError(f"{where}: non-finite value in {line!r}")
    triples = values[5:].reshape(NUM_KEYPOINTS, 3)
    coords = np.concatenate([values[1:5], triples[:, :2].ravel()])
    if coords.min() < 0 or coords.max() > 1:
        raise DatasetError(f"{where}: coordinates outside [0, 1] (normalised by the image size)")
    if not np.isin(triples[:, 2], (0, 1, 2)).all():
        raise DatasetError(f"{where}: keypoint visibility must be 0, 1 or 2")
    cx, cy, w, h = values[1:5] * [width, height, width, height]
    keypoints = triples[:, :2] * [width, height]
    return Instance(np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]), keypoints, triples[:, 2])


def load_yolo_labels(path: str | Path, width: int, height: int) -> tuple[Instance, ...]:
    """Read one YOLO-pose label file back to Instances in pixels of a width x height image."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read ({exc})") from None
    lines = [(n, s) for n, s in enumerate(text.splitlines(), start=1) if s.strip()]
    return tuple(parse_yolo_line(s, width, height, f"{path}:{n}") for n, s in lines)

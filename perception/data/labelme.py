"""Labelme import: hand-labelled JSON files (rectangles plus named keypoints) into the COCO and YOLO-pose formats.

Annotation files are untrusted: each file is checked on its own, and a file that is broken,
partial or points outside the source folder is skipped with a reason, never half-converted.
The labelling convention is in docs/dataset-format.md.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import cv2
import numpy as np

from perception.checks import Checked, Text, integer, non_negative, spec
from perception.data.errors import DatasetError, LabelmeError
from perception.data.image_io import ImageReadError, read_image
from perception.data.sample import Instance, Sample
from perception.data.splits import SplitConfig
from perception.data.writer import DatasetWriter
from perception.errors import ConfigError
from perception.keypoints import (
    KEYPOINT_NAMES,
    NUM_KEYPOINTS,
    VIS_PARTLY_OCCLUDED,
    VIS_VISIBLE,
)

POINT_EDGE_TOLERANCE_PX = 0.5  # Labelme clicks may reach W and H; points this far past the pixel area are clamped


@dataclass(frozen=True)
class LabelmeConfig(Checked):
    """What a Labelme file must look like: the shoot label, how far a point may lie outside its box, size limit."""

    shoot_label: str = spec("tea_shoot", Text(), "rectangle label of a shoot")
    box_margin_px: float = spec(4.0, non_negative("px"), "how far a keypoint may lie outside its shoot's box")
    max_file_bytes: int = spec(64 * 1024 * 1024, integer(1), "largest Labelme JSON file read")

    def check(self) -> None:
        if self.shoot_label in KEYPOINT_NAMES:
            raise ConfigError("shoot_label", self.shoot_label, "must not be a keypoint name")


@dataclass(frozen=True)
class SkippedFile:
    """A Labelme file that was not converted, and why."""

    file: str
    reason: str


@dataclass(frozen=True)
class ImportReport:
    """Which Labelme files were converted, which were skipped (with reasons), and the dataset summary."""

    converted: tuple[str, ...]
    skipped: tuple[SkippedFile, ...]
    summary: dict

    def format(self) -> str:
        """A printable account of the import."""
        lines = [f"converted {len(self.converted)} file(s), skipped {len(self.skipped)}"]
        lines += [f"  skipped {s.file}: {s.reason}" for s in self.skipped]
        return "\n".join(lines)


def _inside(path: Path, root: Path) -> bool:
    """Whether a resolved path lies in the resolved root folder."""
    return path == root or root in path.parents


def resolve_image_path(json_path: Path, image_path: object, src_root: Path) -> Path:
    """The image a Labelme file names, resolved relative to the file's folder and required to lie inside src_root."""
    if not isinstance(image_path, str) or not image_path.strip():
        raise LabelmeError(f"imagePath={image_path!r}: must be a non-empty relative path")
    posix = image_path.replace("\\", "/")
    parts = PurePosixPath(posix).parts
    if posix.startswith("/") or re.match(r"^[A-Za-z]:", posix) or "\x00" in posix:
        raise LabelmeError(f"imagePath={image_path!r}: absolute paths are not allowed")
    if ".." in parts:
        raise LabelmeError(f"imagePath={image_path!r}: '..' is not allowed")
    candidate = json_path.parent.joinpath(*parts)
    try:
        resolved = candidate.resolve(strict=True)
    except (OSError, RuntimeError):
        raise LabelmeError(f"imagePath={image_path!r}: image file not found") from None
    if not _inside(resolved, src_root):
        raise LabelmeError(f"imagePath={image_path!r}: resolves to {resolved}, outside the source folder")
    if not resolved.is_file():
        raise LabelmeError(f"imagePath={image_path!r}: not a regular file")
    return resolved


def _read_image(path: Path, doc: dict) -> np.ndarray:
    """The RGB image, checked against the file's imageWidth/imageHeight when given."""
    try:
        bgr = read_image(path)
    except ImageReadError as exc:
        raise LabelmeError(f"image {path.name!r}: {str(exc).split(': ', 1)[-1]}") from None
    h, w = bgr.shape[:2]
    for key, actual in (("imageWidth", w), ("imageHeight", h)):
        stated = doc.get(key)
        if stated is not None and stated != actual:
            raise LabelmeError(f"{key}={stated!r} but image {path.name!r} is {w}x{h}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _points(shape: dict, index: int, count: int) -> np.ndarray:
    """The shape's `points` as a (count, 2) float array."""
    try:
        pts = np.array(shape.get("points"), dtype=np.float64)
    except (TypeError, ValueError):
        pts = np.zeros((0,))
    if pts.shape != (count, 2) or not np.all(np.isfinite(pts)):
        raise LabelmeError(f"shape {index} ({shape.get('label')!r}): needs {count} finite [x, y] point(s)")
    return pts


def _group_id(shape: dict, index: int) -> int | None:
    """The shape's integer group_id, or None."""
    gid = shape.get("group_id")
    if gid is not None and (isinstance(gid, bool) or not isinstance(gid, int)):
        raise LabelmeError(f"shape {index} ({shape.get('label')!r}): group_id={gid!r} must be an integer or null")
    return gid


def _visibility(shape: dict, index: int) -> int:
    """v=1 for a point flagged {"occluded": true}, else v=2."""
    flags = shape.get("flags") or {}
    if not isinstance(flags, dict):
        raise LabelmeError(f"shape {index} ({shape.get('label')!r}): flags={flags!r} must be an object")
    occluded = flags.get("occluded", False)
    if not isinstance(occluded, bool):
        raise LabelmeError(f"shape {index} ({shape.get('label')!r}): flags.occluded={occluded!r} must be true/false")
    return VIS_PARTLY_OCCLUDED if occluded else VIS_VISIBLE


def _in_image(point: np.ndarray, width: int, height: int, what: str) -> np.ndarray:
    """The point clamped to the pixel area, or LabelmeError if it lies clearly outside the image."""
    lo, hi = -0.5 - POINT_EDGE_TOLERANCE_PX, np.array([width, height]) - 0.5 + POINT_EDGE_TOLERANCE_PX
    if np.any(point < lo) or np.any(point > hi):
        raise LabelmeError(f"{what} at {point.tolist()} lies outside the {width}x{height} image")
    return np.clip(point, -0.5, np.array([width, height]) - 0.5)


def parse_shapes(doc: dict, width: int, height: int, config: LabelmeConfig) -> tuple[Instance, ...]:
    """The instances a Labelme document describes: one per rectangle, its keypoints joined by group_id."""
    shapes = doc.get("shapes")
    if not isinstance(shapes, list):
        raise LabelmeError(f"shapes={type(shapes).__name__}: must be a list")
    boxes: list[tuple[int | None, np.ndarray]] = []
    points: dict[int, dict[int, tuple[np.ndarray, int, int]]] = {}
    for index, shape in enumerate(shapes):
        if not isinstance(shape, dict):
            raise LabelmeError(f"shape {index}: must be an object, got {type(shape).__name__}")
        label, kind, gid = shape.get("label"), shape.get("shape_type"), _group_id(shape, index)
        if label == config.shoot_label:
            if kind != "rectangle":
                raise LabelmeError(f"shape {index} ({label!r}): shape_type={kind!r}, expected 'rectangle'")
            corners = _points(shape, index, 2)
            lo = _in_image(corners.min(axis=0), width, height, f"shape {index} ({label!r}) corner")
            hi = _in_image(corners.max(axis=0), width, height, f"shape {index} ({label!r}) corner")
            if np.any(hi - lo <= 0):
                raise LabelmeError(f"shape {index} ({label!r}): rectangle {corners.tolist()} has no area")
            if gid is not None and any(g == gid for g, _ in boxes):
                raise LabelmeError(f"shape {index} ({label!r}): group_id={gid} already has a rectangle")
            boxes.append((gid, np.concatenate([lo, hi])))
        elif label in KEYPOINT_NAMES:
            if kind != "point":
                raise LabelmeError(f"shape {index} ({label!r}): shape_type={kind!r}, expected 'point'")
            if gid is None:
                raise LabelmeError(f"shape {index} ({label!r}): point has no group_id, so no shoot to belong to")
            j = KEYPOINT_NAMES.index(label)
            group = points.setdefault(gid, {})
            if j in group:
                raise LabelmeError(f"shape {index} ({label!r}): group_id={gid} already has a {label!r} point")
            pt = _in_image(_points(shape, index, 1)[0], width, height, f"shape {index} ({label!r})")
            group[j] = (pt, _visibility(shape, index), index)
        else:
            raise LabelmeError(
                f"shape {index}: unknown label {label!r}; expected {config.shoot_label!r} or one of {KEYPOINT_NAMES}"
            )
    grouped = {gid for gid, _ in boxes if gid is not None}
    orphans = sorted(set(points) - grouped)
    if orphans:
        raise LabelmeError(f"group_id={orphans[0]} has keypoints but no {config.shoot_label!r} rectangle")
    instances = []
    for gid, box in boxes:
        kpts, vis = np.zeros((NUM_KEYPOINTS, 2)), np.zeros(NUM_KEYPOINTS, dtype=np.int64)
        for j, (pt, v, index) in (points.get(gid, {}) if gid is not None else {}).items():
            m = config.box_margin_px
            if np.any(pt < box[:2] - m) or np.any(pt > box[2:] + m):
                raise LabelmeError(
                    f"shape {index} ({KEYPOINT_NAMES[j]!r}) at {pt.tolist()} lies more than {m:g} px outside "
                    f"its group_id={gid} rectangle {box.tolist()}"
                )
            kpts[j], vis[j] = pt, v
        instances.append(Instance(box, kpts, vis))
    return tuple(instances)


def sample_name(json_path: Path, src_root: Path) -> str:
    """A file name for the sample from the JSON's path below src_root (folders joined by '__')."""
    rel = json_path.relative_to(src_root).with_suffix("")
    return re.sub(r"[^A-Za-z0-9._-]", "_", "__".join(rel.parts)).lstrip(".") or "image"


def read_labelme(json_path: str | Path, src_dir: str | Path, config: LabelmeConfig = LabelmeConfig()) -> Sample:
    """One Labelme file as a Sample, or LabelmeError saying what is wrong with it."""
    src_root = Path(src_dir).resolve()
    json_path = Path(json_path)
    try:
        real = json_path.resolve(strict=True)
    except (OSError, RuntimeError):
        raise LabelmeError("file not found") from None
    if not _inside(real, src_root):
        raise LabelmeError(f"resolves to {real}, outside the source folder")
    try:
        if real.stat().st_size > config.max_file_bytes:
            raise LabelmeError(f"larger than max_file_bytes={config.max_file_bytes}")
        doc = json.loads(real.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise LabelmeError(f"not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise LabelmeError(f"top level is {type(doc).__name__}, expected an object")
    image_path = resolve_image_path(json_path, doc.get("imagePath"), src_root)
    image = _read_image(image_path, doc)
    instances = parse_shapes(doc, image.shape[1], image.shape[0], config)
    try:
        name = sample_name(json_path.absolute(), Path(src_dir).absolute())
    except ValueError:
        name = sample_name(real, src_root)
    return Sample(image, instances, name)


def import_labelme(
    src_dir: str | Path,
    out_dir: str | Path,
    *,
    splits: SplitConfig = SplitConfig(),
    imgsz: int | None = None,
    config: LabelmeConfig = LabelmeConfig(),
    image_format: str = "png",
    overwrite: bool = False,
) -> ImportReport:
    """Convert every *.json below src_dir into a dataset at out_dir; bad files are skipped and reported."""
    src = Path(src_dir)
    if not src.is_dir():
        raise DatasetError(f"src_dir={str(src)!r}: not a folder")
    sources = sorted(src.rglob("*.json"))
    if not sources:
        raise DatasetError(f"src_dir={str(src)!r}: holds no Labelme *.json file")
    converted: list[str] = []
    skipped: list[SkippedFile] = []
    with DatasetWriter(out_dir, imgsz, splits, image_format=image_format, overwrite=overwrite) as writer:
        for json_path in sources:
            rel = json_path.relative_to(src).as_posix()
            try:
                writer.add(read_labelme(json_path, src, config))
            except DatasetError as exc:
                skipped.append(SkippedFile(rel, str(exc)))
                continue
            converted.append(rel)
    return ImportReport(tuple(converted), tuple(skipped), writer.summary or {})

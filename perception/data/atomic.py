"""Atomic file output (the project's one atomic writer): a uniquely named temporary file in the same
folder, fsync'ed, given the mode a plain new file would get (0644 under the usual umask), then
os.replace'd over the destination."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from perception.data.errors import DatasetError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode open() would give a new file under the current umask (mkstemp's is always 0600)."""
    return 0o666 & ~_umask()


def dir_mode() -> int:
    """The mode mkdir() would give a new folder under the current umask (mkdtemp's is always 0700)."""
    return 0o777 & ~_umask()


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write `data` to `path` so that readers see either the old file or the whole new one; the
    temporary file is removed on every failure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def partial_dir(out: Path) -> Path:
    """A fresh hidden sibling folder `.NAME.partial-XXXX` to build `out` in (then `swap_in`), with the mode
    a plain new folder would get (the parent is created if needed)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    build = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.partial-"))
    os.chmod(build, dir_mode())  # mkdtemp's 0700 would survive the rename
    return build


def swap_in(built: Path, out: Path, keep=lambda name: False) -> None:
    """Put the finished folder `built` (a sibling of `out`) in place of `out`; entries of the old `out` for
    which keep(name) is true move into the new one first. The old folder is removed only after the swap."""
    built, out = Path(built), Path(out)
    if out.exists():
        for entry in out.iterdir():
            if keep(entry.name) and not (built / entry.name).exists():
                os.replace(entry, built / entry.name)
        trash = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.old-"))
        os.replace(out, trash / out.name)
        os.replace(built, out)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(built, out)


def write_text_atomic(path: Path, text: str) -> None:
    """Write UTF-8 `text` to `path` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def encode_image(image_rgb: np.ndarray, suffix: str) -> bytes:
    """The PNG or JPEG bytes of an RGB uint8 image (deterministic for a given image)."""
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if suffix in (".jpg", ".jpeg") else [cv2.IMWRITE_PNG_COMPRESSION, 6]
    ok, buf = cv2.imencode(suffix, cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise DatasetError(f"cannot encode image as {suffix!r}")
    return buf.tobytes()


def write_image_atomic(path: Path, image_rgb: np.ndarray) -> None:
    """Encode an RGB image by the suffix of `path` and write it atomically."""
    write_bytes_atomic(path, encode_image(image_rgb, Path(path).suffix.lower()))

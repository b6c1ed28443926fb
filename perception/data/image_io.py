"""Reading images from untrusted files: the pixel count is read from the header before anything is decoded,
so a small file that claims 16000 x 16000 pixels (a decompression bomb) is refused instead of filling memory."""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np

from perception.data.errors import DatasetError

MAX_IMAGE_PIXELS = 40_000_000  # 8K UHD is 33 Mpx; the D435i's largest colour mode 2 Mpx

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


class ImageReadError(DatasetError):
    """An image file cannot be read, or claims more pixels than allowed; the message names the file."""


def image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG or JPEG header, None for other formats or a truncated header."""
    if data.startswith(_PNG_SIGNATURE) and len(data) >= 24 and data[12:16] == b"IHDR":
        return struct.unpack(">II", data[16:24])
    if data.startswith(b"\xff\xd8"):
        i = 2
        while i + 9 <= len(data):
            if data[i] != 0xFF:
                return None
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            length = struct.unpack(">H", data[i + 2:i + 4])[0]
            if marker in _JPEG_SOF:
                h, w = struct.unpack(">HH", data[i + 5:i + 9])
                return w, h
            i += 2 + length
    return None


def read_image(path: str | Path, flags: int = cv2.IMREAD_COLOR, max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """cv2.imread with the pixel count checked first (BGR order, as OpenCV gives it)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ImageReadError(f"{path}: cannot read ({exc.strerror})") from None
    size = image_size(data)
    if size is not None and size[0] * size[1] > max_pixels:
        raise ImageReadError(f"{path}: {size[0]}x{size[1]} pixels is more than the {max_pixels:,} allowed")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None:
        raise ImageReadError(f"{path}: not a readable image")
    return img

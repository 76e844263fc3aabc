"""Image file I/O at the reader boundary: colour -> ``(H, W, 3)`` uint8 RGB, depth -> ``(H, W)`` float32 metres.

Files are read as bytes, checked for truncation (PNG must end with its IEND chunk, JPEG with its EOI marker) and
decoded with OpenCV; a file that is missing, truncated or undecodable raises :class:`DataError` naming it.
Depth conventions (DESIGN): 0 = invalid; NaN, non-positive values, the 16-bit "no data" value 65535 and values
beyond ``max_depth`` become 0.
"""
from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading
from pathlib import Path
from typing import Iterator, Optional, Union

import numpy as np

from iglnav_geo.errors import DataError

PathLike = Union[str, "os.PathLike[str]"]

_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"IEND\xaeB`\x82"


def _read_bytes(path: PathLike, what: str) -> bytes:
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{what} not found", str(path), "an existing image file")
    data = path.read_bytes()
    if not data:
        raise DataError(f"{what} is empty", str(path), "a PNG or JPEG image")
    if data.startswith(_PNG_SIG):
        if _PNG_END not in data[-64:]:
            raise DataError(f"{what} is truncated (no PNG end chunk)", str(path), "a complete PNG file")
    elif data[:2] == b"\xff\xd8":
        if b"\xff\xd9" not in data[-256:]:
            raise DataError(f"{what} is truncated (no JPEG end marker)", str(path), "a complete JPEG file")
    return data


_FD_LOCK = threading.Lock()
_CORRUPT_MARKS = ("libpng error", "Corrupt JPEG data", "Premature end of JPEG", "JPEG datastream contains no image")


@contextlib.contextmanager
def _captured_stderr_fd() -> Iterator[list]:
    """Capture what C libraries (libpng, libjpeg) print on file descriptor 2 while decoding.

    Their messages would otherwise appear as stray lines beside the CLI's one-line error; here they become part of
    that error (and a decoder warning about corrupt data marks a partly decoded image as corrupt).
    """
    out: list[str] = []
    with _FD_LOCK:
        try:
            sys.stderr.flush()
            saved = os.dup(2)
        except (OSError, ValueError, AttributeError):
            yield out
            return
        with tempfile.TemporaryFile() as tmp:
            os.dup2(tmp.fileno(), 2)
            try:
                yield out
            finally:
                os.dup2(saved, 2)
                os.close(saved)
                tmp.seek(0)
                out.append(tmp.read().decode(errors="replace"))


def _decode(data: bytes, path: PathLike, what: str, flags: int) -> np.ndarray:
    import cv2

    with _captured_stderr_fd() as msgs:
        img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    msg = " ".join(" ".join(msgs).split())
    if img is None or img.size == 0:
        detail = f" ({msg})" if msg else ""
        raise DataError(f"{what} cannot be decoded{detail}", str(path), "a readable PNG, JPEG or PNM image")
    if any(m in msg for m in _CORRUPT_MARKS):
        raise DataError(f"{what} is corrupt ({msg})", str(path), "an image that decodes without errors")
    return img


def read_color(path: PathLike, size: Optional[tuple[int, int]] = None) -> np.ndarray:
    """Colour image -> ``(H, W, 3)`` uint8 RGB. Grey images are repeated to 3 channels, alpha is dropped, 16-bit
    colour is scaled to 8 bits. ``size=(width, height)`` resizes (area filter) when the image differs."""
    import cv2

    img = _decode(_read_bytes(path, "colour image"), path, "colour image", cv2.IMREAD_UNCHANGED)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise DataError(f"colour image has dtype {img.dtype}", str(path), "8-bit colour")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise DataError(f"colour image has {img.shape[2]} channels", str(path), "1, 3 or 4 channels")
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        img = cv2.resize(img, tuple(int(s) for s in size), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img)


def read_depth_raw(path: PathLike) -> np.ndarray:
    """Depth image as stored (uint16 or float32), 2-D."""
    import cv2

    img = _decode(_read_bytes(path, "depth image"), path, "depth image", cv2.IMREAD_ANYDEPTH)
    if img.ndim != 2:
        raise DataError(f"depth image has {img.shape[2]} channels", str(path), "a single-channel depth image")
    if img.dtype not in (np.uint16, np.float32):
        raise DataError(f"depth image has dtype {img.dtype}", str(path), "16-bit integer (or 32-bit float) depth")
    return img


def depth_to_metres(raw: np.ndarray, scale: float, max_depth: Optional[float] = None) -> np.ndarray:
    """Stored depth -> float32 metres (``raw / scale``), invalid (NaN, <= 0, 65535 in uint16, > max_depth) -> 0."""
    if raw.dtype == np.uint16:
        d = raw.astype(np.float32) / np.float32(scale)
        d[raw == 65535] = 0.0
    else:
        d = raw.astype(np.float32) / np.float32(scale)
        d[~np.isfinite(d)] = 0.0
    d[d < 0] = 0.0
    if max_depth is not None:
        d[d > max_depth] = 0.0
    return d


def read_depth(path: PathLike, scale: float, max_depth: Optional[float] = None) -> np.ndarray:
    """Depth image -> ``(H, W)`` float32 metres with 0 = invalid."""
    return depth_to_metres(read_depth_raw(path), scale, max_depth)


def image_size(path: PathLike, what: str = "image") -> tuple[int, int]:
    """``(width, height)`` of an image file, from the PNG header when possible (no full decode)."""
    data = _read_bytes(path, what)
    if data.startswith(_PNG_SIG) and len(data) >= 24 and data[12:16] == b"IHDR":
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    import cv2

    img = _decode(data, path, what, cv2.IMREAD_UNCHANGED)
    return img.shape[1], img.shape[0]


def write_color(path: PathLike, rgb: np.ndarray) -> None:
    """``(H, W, 3)`` uint8 RGB -> PNG/JPEG by extension (atomic)."""
    import cv2

    from iglnav_geo.io_utils import atomic_path

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)):
            raise DataError("colour image could not be written", str(path), "a writable .png or .jpg path")


def write_depth(path: PathLike, depth_m: np.ndarray, scale: float = 1000.0) -> None:
    """``(H, W)`` float metres -> uint16 PNG of ``round(depth * scale)`` (0 invalid; clipped to 65534) (atomic)."""
    import cv2

    from iglnav_geo.io_utils import atomic_path

    d = np.asarray(depth_m, dtype=np.float64)
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    raw = np.clip(np.round(d * scale), 0, 65534).astype(np.uint16)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), raw):
            raise DataError("depth image could not be written", str(path), "a writable .png path")

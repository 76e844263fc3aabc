"""Redwood / Open3D RGB-D folders (format ``redwood``; alias ``open3d``).

Layout: ``color/`` or ``image/`` and ``depth/`` (uint16 millimetres, ``depth_scale`` 1000), paired in sorted name
order (the counts must match); poses from ``trajectory.log`` (preferred) or ``odometry.log`` in Open3D's log format
(per frame a header line of 3 integers, the first the frame index, then the 4x4 camera-to-world matrix, OpenCV
camera axes), or the file given as ``trajectory=``. Intrinsics: a JSON in Open3D's ``PinholeCameraIntrinsic``
layout (``width``, ``height``, ``intrinsic_matrix`` column-major 3x3) given as ``camera=``, or the first such
``*.json`` in the folder or its parent, else Open3D's PrimeSense default 525/525/319.5/239.5.
World: the dataset's (the Open3D TestData is ICL-NUIM's synthetic living room, not gravity-aligned).
Timestamps: position / ``fps`` (30).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np

from iglnav_geo.data.base import DEFAULT_MAX_DEPTH, Dataset, FrameRecord, Reader, camera_for_images, register
from iglnav_geo.data.poses import read_open3d_log
from iglnav_geo.errors import CameraError, DataError, PoseError
from iglnav_geo.geometry.camera import Camera

NAME = "redwood"
EXPECTS = "color/ or image/ + depth/ (mm) [+ trajectory.log or odometry.log, Open3D camera JSON]"
PRIMESENSE = (525.0, 525.0, 319.5, 239.5)
_IMG_EXT = (".png", ".jpg", ".jpeg")


def _color_dir(path: Path) -> Optional[Path]:
    for name in ("color", "image", "rgb"):
        if (path / name).is_dir():
            return path / name
    return None


def detect(path: Path) -> bool:
    return path.is_dir() and (path / "depth").is_dir() and _color_dir(path) is not None


def _images(folder: Path) -> list[Path]:
    return sorted(f for f in folder.iterdir() if f.suffix.lower() in _IMG_EXT)


def read_open3d_camera(path: Path, size: Optional[tuple[int, int]] = None) -> Camera:
    """Open3D ``PinholeCameraIntrinsic`` JSON (column-major ``intrinsic_matrix``) -> :class:`Camera`.

    ``size=(width, height)`` is used when the file has no ``width``/``height``."""
    try:
        d = json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataError(f"camera file is not valid JSON ({e})", str(path), "an Open3D camera JSON") from None
    exp = '{"width", "height", "intrinsic_matrix": [9 numbers, column-major]}'
    if not isinstance(d, dict) or "intrinsic_matrix" not in d:
        raise CameraError("camera file has no intrinsic_matrix", str(path), exp)
    m = d["intrinsic_matrix"]
    if not isinstance(m, list) or len(m) != 9:
        raise CameraError(f"intrinsic_matrix has {len(m) if isinstance(m, list) else 'no'} values", str(path), exp)
    try:
        K = np.array(m, dtype=np.float64).reshape(3, 3).T  # column-major
        w, h = d.get("width", size[0] if size else None), d.get("height", size[1] if size else None)
        return Camera.from_K(K, w, h)
    except (TypeError, ValueError):
        raise CameraError("intrinsic_matrix holds a non-number", str(path), exp) from None
    except CameraError as e:
        raise CameraError(e.what, f"{path} {e.where}", e.expected) from None


def _find_camera_json(path: Path) -> Optional[Path]:
    for folder in (path, path.parent):
        for f in sorted(folder.glob("*.json")):
            try:
                d = json.loads(f.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError, OSError):
                continue
            if isinstance(d, dict) and "intrinsic_matrix" in d:
                return f
    return None


def open(path: Path, max_depth: Optional[float] = DEFAULT_MAX_DEPTH, camera=None, trajectory=None,
         depth_scale: float = 1000.0, fps: float = 30.0) -> Dataset:
    path = Path(path)
    cdir = _color_dir(path)
    if cdir is None or not (path / "depth").is_dir():
        raise DataError("no color/ (or image/) and depth/ folders", str(path), EXPECTS)
    colors, depths = _images(cdir), _images(path / "depth")
    if not depths:
        raise DataError("no depth images", str(path / "depth"), "PNG depth images")
    if len(colors) != len(depths):
        raise DataError(f"{len(colors)} colour images for {len(depths)} depth images", str(cdir),
                        "one colour image per depth image")
    poses = None
    log = Path(trajectory) if trajectory else next(
        (path / n for n in ("trajectory.log", "odometry.log") if (path / n).is_file()), None)
    meta: dict = {"world": "dataset (not gravity-aligned)"}
    if log is not None:
        ids, P = read_open3d_log(log)
        by_id = dict(zip(ids.tolist(), P))
        if len(by_id) != len(ids):
            raise PoseError("log holds a frame index twice", str(log), "one block per frame")
        missing = [i for i in range(len(depths)) if i not in by_id]
        if missing:
            raise PoseError(f"log has {len(P)} poses, none for frame {missing[0]}", str(log),
                            f"a pose for each of the {len(depths)} frames")
        poses = [by_id[i] for i in range(len(depths))]
        meta["trajectory"] = str(log)
    records = [FrameRecord(c, d, None if poses is None else poses[i], i / fps, i)
               for i, (c, d) in enumerate(zip(colors, depths))]
    cam_file = Path(camera) if camera else _find_camera_json(path)
    if cam_file is not None:
        if not cam_file.is_file():
            raise DataError("camera file not found", str(cam_file), "an Open3D camera JSON")
        from iglnav_geo.data.images import image_size

        cam = read_open3d_camera(cam_file, size=image_size(depths[0], "depth image"))
        meta["intrinsics"] = str(cam_file)
    else:
        fx, fy, cx, cy = PRIMESENSE
        cam = camera_for_images(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), depths[0], "PrimeSense default")
        meta["intrinsics"] = "default PrimeSense 525/525/319.5/239.5"
    return Dataset(path, NAME, cam, records, depth_scale=depth_scale, max_depth=max_depth, meta=meta)


register(Reader(NAME, EXPECTS, detect, open, aliases=("open3d", "icl-nuim"), priority=90))

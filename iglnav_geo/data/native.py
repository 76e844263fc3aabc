"""The project-native RGB-D folder (format ``native``): what :func:`write_native` writes and this reader reads.

Layout (version 1)::

    DIR/
      meta.json        {"format": "iglnav-native", "version": 1, "frames": N, "depth_scale": 1000.0,
                        "depth_encoding": "uint16 png, metres = value / depth_scale, 0 = invalid",
                        "poses": true|false, "world": "...", ...free keys}
      camera.json      the CLI's CAMERA JSON {"width", "height", "fx", "fy", "cx", "cy"} (OpenCV, pixels)
      rgb/000000.png   8-bit RGB colour (PNG; .jpg also read), one per frame, numbered from 0 without gaps
      depth/000000.png 16-bit depth, metres * depth_scale (default 1000: millimetres), 0 = invalid
      timestamps.txt   one timestamp (seconds) per line, frame order
      trajectory.txt   optional, TUM 'timestamp tx ty tz qx qy qz qw' per frame in frame order: T_world_cam,
                       camera-to-world, OpenCV camera axes, world z-up (the project's conventions)

The folder is written under a temporary name beside ``DIR`` and renamed into place when complete, so a reader
never sees half a dataset. Without ``meta.json`` a folder with ``camera.json``, ``rgb/`` and ``depth/`` is read with
``depth_scale`` 1000.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Iterable, Optional

import numpy as np

from iglnav_geo.data.base import DEFAULT_MAX_DEPTH, Dataset, FrameRecord, Reader, first_existing, register
from iglnav_geo.data.frame import RGBDFrame
from iglnav_geo.errors import DataError, FormatError
from iglnav_geo.geometry.camera import Camera

NAME = "native"
FORMAT_ID = "iglnav-native"
VERSION = 1
EXPECTS = "meta.json + camera.json + rgb/NNNNNN.png + depth/NNNNNN.png (uint16) [+ trajectory.txt]"


def detect(path: Path) -> bool:
    if not path.is_dir():
        return False
    if (path / "meta.json").is_file():
        try:
            return json.loads((path / "meta.json").read_text()).get("format") == FORMAT_ID
        except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
            return False
    tum_lists = (path / "rgb.txt").is_file() and (path / "depth.txt").is_file()  # a TUM folder with a camera.json
    return (path / "camera.json").is_file() and (path / "rgb").is_dir() and (path / "depth").is_dir() and not tum_lists


def _read_meta(path: Path) -> dict:
    f = path / "meta.json"
    if not f.is_file():
        return {"format": FORMAT_ID, "version": VERSION, "depth_scale": 1000.0}
    try:
        meta = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataError(f"meta file is not valid JSON ({e})", str(f), "a JSON object") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_ID:
        raise FormatError("meta file does not name the native format", str(f), f'"format": "{FORMAT_ID}"')
    if int(meta.get("version", 0)) > VERSION:
        raise FormatError(f"native format version {meta.get('version')}", str(f), f"version <= {VERSION}")
    s = meta.get("depth_scale", 1000.0)
    if not isinstance(s, (int, float)) or not np.isfinite(s) or s <= 0:
        raise DataError(f"depth_scale is {s!r}", f"{f} field 'depth_scale'", "a positive number")
    return meta


def open(path: Path, max_depth: Optional[float] = DEFAULT_MAX_DEPTH) -> Dataset:
    from iglnav_geo.data.poses import read_tum_trajectory

    path = Path(path)
    meta = _read_meta(path)
    camera = Camera.from_json(path / "camera.json")
    depth_files = sorted((path / "depth").glob("*.png")) if (path / "depth").is_dir() else []
    if not depth_files:
        raise DataError("no depth images", str(path / "depth"), "depth/000000.png ...")
    n = len(depth_files)
    for i, f in enumerate(depth_files):
        if f.stem != f"{i:06d}":
            raise DataError(f"depth image {f.name} out of sequence", str(f), f"{i:06d}.png (numbered from 0)")
    if "frames" in meta and int(meta["frames"]) != n:
        raise DataError(f"meta.json says {meta['frames']} frames but depth/ holds {n}", str(path / "meta.json"),
                        "one depth image per frame")
    colors = []
    for i in range(n):
        c = first_existing(path / "rgb" / f"{i:06d}.png", path / "rgb" / f"{i:06d}.jpg")
        if c is None:
            raise DataError("colour image not found", str(path / "rgb" / f"{i:06d}.png"), "one colour image per frame")
        colors.append(c)
    ts = np.arange(n, dtype=np.float64) / 30.0
    poses = None
    traj = path / "trajectory.txt"
    if traj.is_file():
        t_traj, poses = read_tum_trajectory(traj)
        if len(poses) != n:
            raise DataError(f"trajectory has {len(poses)} poses for {n} frames", str(traj), "one pose per frame")
        ts = t_traj
    elif (path / "timestamps.txt").is_file():
        f = path / "timestamps.txt"
        vals = [ln.split("#", 1)[0].strip() for ln in f.read_text().splitlines()]
        vals = [v for v in vals if v]
        try:
            ts = np.array([float(v) for v in vals])
        except ValueError:
            raise DataError("timestamps hold a non-number", str(f), "one number per line") from None
        if ts.size != n:
            raise DataError(f"{ts.size} timestamps for {n} frames", str(f), "one timestamp per frame")
    records = [FrameRecord(colors[i], depth_files[i], None if poses is None else poses[i], float(ts[i]), i)
               for i in range(n)]
    ds_meta = {"world": meta.get("world", "z-up (native)"), "native": meta}
    return Dataset(path, NAME, camera, records, depth_scale=float(meta.get("depth_scale", 1000.0)),
                   max_depth=max_depth, meta=ds_meta)


def write_native(path, frames: Iterable[RGBDFrame], camera: Camera, *, depth_scale: float = 1000.0,
                 overwrite: bool = False, rgb_ext: str = "png", meta: Optional[dict] = None,
                 progress=None) -> Path:
    """Write ``frames`` as a native folder at ``path`` (atomically: temp folder, then rename). Returns ``path``.

    Every frame must have ``camera``'s size; poses are written (``trajectory.txt``) when every frame has one.
    ``overwrite=False`` refuses an existing ``path``. ``progress`` wraps the iterable (e.g. a tqdm factory).
    """
    from iglnav_geo.data.images import write_color, write_depth
    from iglnav_geo.data.poses import write_tum_trajectory
    from iglnav_geo.io_utils import atomic_write_json, atomic_write_text

    path = Path(path)
    if rgb_ext not in ("png", "jpg"):
        raise DataError(f"colour extension '{rgb_ext}'", "rgb_ext", "png or jpg")
    if path.exists() and not overwrite:
        raise DataError("output folder exists", str(path), "a new folder (or overwrite=True)")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        (tmp / "rgb").mkdir()
        (tmp / "depth").mkdir()
        ts, poses = [], []
        it = frames if progress is None else progress(frames)
        for i, fr in enumerate(it):
            if fr.depth.shape != camera.shape:
                raise DataError(f"frame {i} is {fr.depth.shape[1]}x{fr.depth.shape[0]} but the camera is "
                                f"{camera.width}x{camera.height}", str(path), "frames at the camera's size")
            write_color(tmp / "rgb" / f"{i:06d}.{rgb_ext}", fr.rgb)
            write_depth(tmp / "depth" / f"{i:06d}.png", fr.depth, depth_scale)
            ts.append(float(fr.timestamp))
            poses.append(fr.T_world_cam)
        if not ts:
            raise DataError("no frames to write", str(path), "at least one frame")
        has_poses = all(p is not None for p in poses)
        if has_poses:
            write_tum_trajectory(tmp / "trajectory.txt", ts, np.stack(poses))
        atomic_write_text(tmp / "timestamps.txt", "".join(f"{t:.6f}\n" for t in ts))
        atomic_write_json(tmp / "camera.json", camera.to_dict())
        m = {"format": FORMAT_ID, "version": VERSION, "frames": len(ts), "depth_scale": float(depth_scale),
             "depth_encoding": "uint16 png, metres = value / depth_scale, 0 = invalid", "poses": has_poses,
             "world": "z-up, metres; T_world_cam camera-to-world, OpenCV camera axes"}
        m.update(meta or {})
        atomic_write_json(tmp / "meta.json", m)
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
            old.rmdir()
            path.rename(old)
            tmp.rename(path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


register(Reader(NAME, EXPECTS, detect, open))

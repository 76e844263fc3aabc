"""7-Scenes / 3DMatch / SUN3D frame folders (format ``7scenes``; aliases ``3dmatch``, ``sun3d``).

Layout: ``frame-XXXXXX.color.{png,jpg}``, ``frame-XXXXXX.depth.png`` (uint16 millimetres, 65535 = invalid),
``frame-XXXXXX.pose.txt`` (4x4 camera-to-world, OpenCV camera axes), either in the folder itself or in its
``seq-NN/`` subfolders (concatenated in name order; they share the scene's world).
Intrinsics: ``camera-intrinsics.txt`` (3x3) in the folder or its parent; the original 7-Scenes has none, and then
fx = fy = 585, cx = 320, cy = 240 are used (``frame.meta["intrinsics"] == "default 7-Scenes"``).
World: when ``gravity-direction.txt`` (the gravity vector in the dataset world) is present the world is rotated so
that gravity is -z (``gravity_align=True``), otherwise the dataset's world is kept (``ds.meta["world"]``).
Timestamps: frame number / ``fps`` (30 Hz Kinect); successive ``seq-NN`` folders are offset to keep time increasing.
Frame ``index`` is the position in the whole dataset; the file number is ``frame.meta["frame_id"]`` (what
:meth:`Dataset.by_number` and ``--frames`` select by; absent numbers are gaps that ``iglnav info`` lists). A
frame whose colour image or pose file exists without its depth image is an error, never skipped.
Known: 7-Scenes colour and depth are not registered to each other (a few pixels off); the poses and the
intrinsics are the depth camera's.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Optional

import numpy as np

from iglnav_geo.data.base import (DEFAULT_MAX_DEPTH, Dataset, FrameRecord, Reader, camera_for_images,
                                  first_existing, gravity_alignment, read_K_file, register)
from iglnav_geo.data.poses import read_matrix_file
from iglnav_geo.errors import DataError, PoseError

NAME = "7scenes"
EXPECTS = "frame-XXXXXX.color.png|jpg + .depth.png (mm) [+ .pose.txt, camera-intrinsics.txt], or seq-NN/ folders"
DEFAULT_K = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])
_DEPTH_RE = re.compile(r"^frame-(\d+)\.depth\.png$")
_OTHER_RE = re.compile(r"^frame-(\d+)\.(?:color\.png|color\.jpg|pose\.txt)$")


def _frame_dirs(path: Path) -> list[Path]:
    if not path.is_dir():
        return []
    if any(_DEPTH_RE.match(p.name) for p in path.iterdir()):
        return [path]
    return [d for d in sorted(path.glob("seq*")) if d.is_dir() and any(_DEPTH_RE.match(p.name) for p in d.iterdir())]


def detect(path: Path) -> bool:
    return bool(_frame_dirs(path))


def open(path: Path, max_depth: Optional[float] = DEFAULT_MAX_DEPTH, gravity_align: bool = True,
         fps: float = 30.0, depth_scale: float = 1000.0, format_name: str = NAME) -> Dataset:
    path = Path(path)
    dirs = _frame_dirs(path)
    if not dirs:
        raise DataError("no frame-XXXXXX.depth.png files", str(path), EXPECTS)
    records: list[FrameRecord] = []
    t_offset = 0.0
    for d in dirs:
        frames = sorted((int(m.group(1)), p) for p in d.iterdir() if (m := _DEPTH_RE.match(p.name)))
        have = {num for num, _ in frames}
        for p in sorted(d.iterdir()):  # a colour image or pose without its depth image: never skipped silently
            m = _OTHER_RE.match(p.name)
            if m and int(m.group(1)) not in have:
                raise DataError("depth image not found", str(d / f"frame-{m.group(1)}.depth.png"),
                                f"a depth image for {p.name} (or remove the frame's other files)")
        t_last = t_offset
        for num, depth in frames:
            stem = depth.name[: -len(".depth.png")]
            color = first_existing(d / f"{stem}.color.png", d / f"{stem}.color.jpg")
            if color is None:
                raise DataError("colour image not found", f"{d / stem}.color.png (or .jpg)",
                                f"a colour image for {depth.name}")
            pose_file = d / f"{stem}.pose.txt"
            T = read_matrix_file(pose_file) if pose_file.is_file() else None
            t = t_offset + num / fps
            t_last = max(t_last, t)
            records.append(FrameRecord(color=color, depth=depth, T_world_cam=T, timestamp=t, index=len(records),
                                       meta={"frame_id": num, "sequence": d.name}))
        t_offset = t_last + 1.0
    n_pose = sum(r.T_world_cam is not None for r in records)
    if 0 < n_pose < len(records):
        missing = next(r for r in records if r.T_world_cam is None)
        raise PoseError("pose file not found", str(missing.depth.parent / (missing.depth.name[:-10] + ".pose.txt")),
                        "a .pose.txt for every frame (or for none)")

    meta: dict = {"world": "dataset (no gravity-direction.txt)"}
    k_file = first_existing(dirs[0] / "camera-intrinsics.txt", path / "camera-intrinsics.txt",
                            path.parent / "camera-intrinsics.txt")
    if k_file is not None:
        K = read_K_file(k_file)
        meta["intrinsics"] = str(k_file)
        where = str(k_file)
    else:
        K = DEFAULT_K
        meta["intrinsics"] = "default 7-Scenes"
        meta["frame_meta"] = {"intrinsics": "default 7-Scenes (fx=fy=585, cx=320, cy=240): no camera-intrinsics.txt"}
        where = "default 7-Scenes intrinsics"
    camera = camera_for_images(K, records[0].depth, where)

    g_file = first_existing(dirs[0] / "gravity-direction.txt", path / "gravity-direction.txt",
                            path.parent / "gravity-direction.txt")
    if g_file is not None and gravity_align and n_pose:
        g = _read_gravity(g_file)
        A = gravity_alignment(g)
        records = [FrameRecord(r.color, r.depth, A @ r.T_world_cam, r.timestamp, r.index, r.meta) for r in records]
        meta["world"] = f"z-up: rotated so that the gravity of {g_file.name} is -z"
        meta["T_world_dataset"] = A.tolist()
    elif g_file is not None:
        meta["world"] = "dataset (gravity_align=False)"
    return Dataset(path, format_name, camera, records, depth_scale=depth_scale, max_depth=max_depth, meta=meta)


def _read_gravity(path: Path) -> np.ndarray:
    try:
        g = np.array([float(x) for x in path.read_text().split()], dtype=np.float64)
    except ValueError:
        raise DataError("gravity direction holds a non-number", str(path), "3 numbers") from None
    if g.size != 3:
        raise DataError(f"gravity direction has {g.size} values", str(path), "3 numbers")
    if not np.all(np.isfinite(g)):
        raise DataError("gravity direction is not finite", str(path), "3 finite numbers")
    if np.linalg.norm(g) < 1e-9:
        raise DataError("gravity direction is all zero", str(path), "a non-zero vector (3 numbers)")
    return g


register(Reader(NAME, EXPECTS, detect, open, aliases=("3dmatch", "sun3d", "7-scenes")))

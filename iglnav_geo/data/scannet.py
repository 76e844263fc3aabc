"""ScanNet exports as written by ScanNet's ``reader.py`` / ``SensorData.export_*`` (format ``scannet``).

Layout: ``color/N.jpg``, ``depth/N.png`` (uint16 millimetres), ``pose/N.txt`` (4x4 camera-to-world, OpenCV
camera axes), ``intrinsic/intrinsic_depth.txt`` (4x4; top-left 3x3 is K). Frames are numbered N = 0, 1, ...
(sorted numerically). Real exports have 1296x968 colour and 640x480 depth: the colour image is resized (area
filter) to the depth size and ``frame.meta["color_resized"]`` says so; the camera is the depth camera.
World: the ScanNet scan frame (z-up, not axis-aligned). Real exports mark lost-tracking frames with ``-inf`` poses:
they are an error unless ``skip_invalid_poses=True`` (then those frames are dropped and counted in
``ds.meta["dropped_frames"]``). Timestamps: frame number / ``fps`` (30).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

from iglnav_geo.data.base import (DEFAULT_MAX_DEPTH, Dataset, FrameRecord, Reader, camera_for_images,
                                  first_existing, read_K_file, register)
from iglnav_geo.data.images import image_size
from iglnav_geo.data.poses import read_matrix_file
from iglnav_geo.errors import DataError, PoseError

NAME = "scannet"
EXPECTS = "color/N.jpg + depth/N.png (mm) + pose/N.txt + intrinsic/intrinsic_depth.txt"


def detect(path: Path) -> bool:
    return (path.is_dir() and (path / "color").is_dir() and (path / "depth").is_dir()
            and ((path / "intrinsic").is_dir() or (path / "pose").is_dir()))


def _numbered(folder: Path, ext: tuple[str, ...]) -> dict[int, Path]:
    out = {}
    if folder.is_dir():
        for f in folder.iterdir():
            if f.suffix.lower() in ext and f.stem.isdigit():
                out[int(f.stem)] = f
    return out


def open(path: Path, max_depth: Optional[float] = DEFAULT_MAX_DEPTH, fps: float = 30.0,
         skip_invalid_poses: bool = False) -> Dataset:
    path = Path(path)
    depth = _numbered(path / "depth", (".png",))
    color = _numbered(path / "color", (".jpg", ".png"))
    if not depth:
        raise DataError("no depth images", str(path / "depth"), "depth/0.png, depth/1.png, ...")
    k_file = first_existing(path / "intrinsic" / "intrinsic_depth.txt")
    if k_file is None:
        raise DataError("intrinsics not found", str(path / "intrinsic" / "intrinsic_depth.txt"),
                        "a 4x4 depth intrinsic matrix")
    has_pose_dir = (path / "pose").is_dir()
    if set(color) - set(depth):  # a colour image without its depth image is an error, never skipped
        num = min(set(color) - set(depth))
        raise DataError("depth image not found", str(path / "depth" / f"{num}.png"),
                        f"a depth image for {color[num].relative_to(path)}")
    records, dropped = [], 0
    for num in sorted(depth):
        if num not in color:
            raise DataError("colour image not found", str(path / "color" / f"{num}.jpg"),
                            f"a colour image for depth/{num}.png")
        T = None
        if has_pose_dir:
            pf = path / "pose" / f"{num}.txt"
            try:
                T = read_matrix_file(pf)
            except PoseError:
                if skip_invalid_poses and pf.is_file():
                    dropped += 1
                    continue
                raise
        records.append(FrameRecord(color[num], depth[num], T, num / fps, len(records), meta={"frame_id": num}))
    if not records:
        raise DataError("every frame has an invalid pose", str(path / "pose"), "some valid poses")
    camera = camera_for_images(read_K_file(k_file), records[0].depth, str(k_file))
    cw, ch = image_size(records[0].color, "colour image")
    resized = (cw, ch) != (camera.width, camera.height)
    meta = {"world": "dataset (ScanNet scan frame, z-up)", "intrinsics": str(k_file), "dropped_frames": dropped}
    if resized:
        meta["frame_meta"] = {"color_resized": f"{cw}x{ch} -> {camera.width}x{camera.height} (depth size)"}
        meta["notes"] = f"colour {cw}x{ch} resized to the depth size {camera.width}x{camera.height}"
    return Dataset(path, NAME, camera, records, depth_scale=1000.0, max_depth=max_depth, resize_color=True,
                   meta=meta)


register(Reader(NAME, EXPECTS, detect, open))

"""Replica in the NICE-SLAM layout (format ``replica``).

Layout: ``results/frameXXXXXX.jpg`` (colour), ``results/depthXXXXXX.png`` (uint16, metres = value / 6553.5),
``traj.txt`` (one row-major 4x4 camera-to-world per line; line i is frame i), ``cam_params.json``
(``{"camera": {"w", "h", "fx", "fy", "cx", "cy", "scale"}}``) in the folder or its parent. A folder holding a
single such scene folder (e.g. ``replica-office0/`` with ``office0/``) is opened as that scene.
Conventions, checked against the mesh (tests/test_data_replica.py ray-casts ``office0_mesh.ply`` at these poses
and matches the shipped depth to well under 1 cm): ``traj.txt`` poses already use OpenCV camera axes (x right,
y down, z forward), and the Replica world is z-up, so both are kept as they are.
Without ``cam_params.json`` the NICE-SLAM Replica defaults are used: 1200x680, fx = fy = 600, cx = 599.5,
cy = 339.5, scale 6553.5. Timestamps: frame number / ``fps`` (nominal 30).
"""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Optional

import numpy as np

from iglnav_geo.data.base import DEFAULT_MAX_DEPTH, Dataset, FrameRecord, Reader, first_existing, register
from iglnav_geo.data.poses import read_flat_matrices
from iglnav_geo.errors import CameraError, DataError
from iglnav_geo.geometry.camera import Camera

NAME = "replica"
EXPECTS = "results/frameXXXXXX.jpg + results/depthXXXXXX.png (/6553.5) + traj.txt [+ cam_params.json]"
DEFAULT_PARAMS = {"w": 1200, "h": 680, "fx": 600.0, "fy": 600.0, "cx": 599.5, "cy": 339.5, "scale": 6553.5}
_DEPTH_RE = re.compile(r"^depth(\d+)\.png$")
_COLOR_RE = re.compile(r"^frame(\d+)\.(?:jpg|png)$")


def _is_scene(p: Path) -> bool:
    r = p / "results"
    return r.is_dir() and (p / "traj.txt").is_file() and any(_DEPTH_RE.match(f.name) for f in r.iterdir())


def _scene_dir(path: Path) -> Optional[Path]:
    if not path.is_dir():
        return None
    if _is_scene(path):
        return path
    subs = [d for d in sorted(path.iterdir()) if d.is_dir() and _is_scene(d)]
    return subs[0] if len(subs) == 1 else None


def detect(path: Path) -> bool:
    return _scene_dir(path) is not None


def _read_params(path: Path) -> dict:
    try:
        d = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataError(f"camera parameters are not valid JSON ({e})", str(path), "a JSON object") from None
    cam = d.get("camera", d) if isinstance(d, dict) else None
    if not isinstance(cam, dict):
        raise CameraError("camera parameters hold no object", str(path), '{"camera": {"w", "h", "fx", ...}}')
    missing = [k for k in ("w", "h", "fx", "fy", "cx", "cy") if k not in cam]
    if missing:
        raise CameraError(f"camera parameters miss {', '.join(missing)}", str(path),
                          'keys "w", "h", "fx", "fy", "cx", "cy" (and "scale")')
    out = {**DEFAULT_PARAMS, **cam}
    if not isinstance(out["scale"], (int, float)) or not np.isfinite(out["scale"]) or out["scale"] <= 0:
        raise CameraError(f"depth scale is {out['scale']!r}", f"{path} field 'scale'", "a positive number")
    return out


def open(path: Path, max_depth: Optional[float] = DEFAULT_MAX_DEPTH, fps: float = 30.0) -> Dataset:
    path = Path(path)
    scene = _scene_dir(path)
    if scene is None:
        raise DataError("no NICE-SLAM Replica scene", str(path), EXPECTS)
    pfile = first_existing(scene / "cam_params.json", scene.parent / "cam_params.json")
    params = _read_params(pfile) if pfile else dict(DEFAULT_PARAMS)
    where = str(pfile) if pfile else "default Replica camera"
    try:
        camera = Camera(int(params["w"]), int(params["h"]), params["fx"], params["fy"], params["cx"], params["cy"])
    except (CameraError, TypeError, ValueError) as e:
        what = e.what if isinstance(e, CameraError) else str(e)
        raise CameraError(what, where, "positive width/height and finite intrinsics with fx, fy > 0") from None
    traj = read_flat_matrices(scene / "traj.txt")
    res = scene / "results"
    frames = sorted((int(m.group(1)), f) for f in res.iterdir() if (m := _DEPTH_RE.match(f.name)))
    have = {num for num, _ in frames}
    for f in sorted(res.iterdir()):  # a colour image without its depth image is an error, never skipped
        m = _COLOR_RE.match(f.name)
        if m and int(m.group(1)) not in have:
            raise DataError("depth image not found", str(res / f"depth{m.group(1)}.png"), f"a depth image for {f.name}")
    records = []
    for num, dfile in frames:
        cfile = first_existing(res / f"frame{num:06d}.jpg", res / f"frame{num:06d}.png")
        if cfile is None:
            raise DataError("colour image not found", str(res / f"frame{num:06d}.jpg"),
                            f"a colour image for {dfile.name}")
        if num >= len(traj):
            raise DataError(f"traj.txt has {len(traj)} poses, none for frame {num}", str(scene / "traj.txt"),
                            "one pose line per frame")
        records.append(FrameRecord(cfile, dfile, traj[num], num / fps, len(records), meta={"frame_id": num}))
    meta = {"world": "z-up (Replica world)", "intrinsics": where, "trajectory_poses": len(traj)}
    return Dataset(scene, NAME, camera, records, depth_scale=float(params["scale"]), max_depth=max_depth, meta=meta)


register(Reader(NAME, EXPECTS, detect, open, aliases=("nice-slam", "replica-nice-slam")))

"""``iglnav info``'s job: open a dataset, read its first frame (every frame with ``check``) and describe it as one
JSON-able report (format, frames, camera, poses, lens, first frame's depth); optionally write its cameras.

    >>> job = InfoJob(data="../shared/data/7scenes-redkitchen", camera_json="runs/cam.json").validate()
    >>> report = describe(job)   # report["first_frame"], report["path_length"], report["camera_json"], ...
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from iglnav_geo.errors import ConfigError, DataError


@dataclass
class InfoJob:
    """What ``iglnav info`` was asked (option names as on the command line, in snake_case)."""
    data: str
    format: Optional[str] = None
    max_depth: float = 20.0
    check: bool = False
    camera_json: Optional[str] = None
    registration: Optional[str] = None
    calibration: Optional[str] = None
    ground_truth: Optional[str] = None

    def validate(self) -> "InfoJob":
        if not self.max_depth > 0:
            raise ConfigError(f"max depth {self.max_depth}", "--max-depth", "a positive number of metres")
        return self


def describe(job: InfoJob, progress: Optional[Callable] = None) -> dict:
    """The dataset's report (:meth:`~iglnav_geo.data.base.Dataset.info` plus ``first_frame``, ``checked_frames``,
    ``path_length`` with poses, ``camera_json`` when the cameras were written). ``progress(iterable, total)``
    wraps the frames read with ``check``."""
    from iglnav_geo.data import open_dataset
    from iglnav_geo.data.sevenscenes import reader_options

    ds = open_dataset(job.data, format=job.format, max_depth=job.max_depth,
                      **reader_options(job.data, job.format, job.registration, job.calibration, job.ground_truth))
    if len(ds) == 0:
        raise DataError("dataset has no frames", job.data, "at least one frame")
    first = ds[0]
    if job.check:
        checked = ds.check(progress=None if progress is None else (lambda it: progress(it, len(ds))))
    else:
        checked = 1
    d = ds.info()
    valid = first.depth > 0
    d["first_frame"] = {
        "color": first.meta.get("color_path"),
        "depth": first.meta.get("depth_path"),
        "valid_depth_fraction": float(valid.mean()),
        "depth_range": [float(first.depth[valid].min()), float(first.depth[valid].max())] if valid.any() else None,
    }
    d["checked_frames"] = checked
    if job.camera_json is not None:
        d["camera_json"] = write_cameras(ds, job.camera_json)
    if ds.has_poses:
        P = ds.poses()
        steps = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1) if len(P) > 1 else np.zeros(0)
        d["path_length"] = float(steps.sum())
    return d


def write_cameras(ds, path: str) -> dict:
    """Write the colour photos' camera to ``path``; where the frames' camera differs, write it beside."""
    from pathlib import Path

    reg = (ds.meta.get("registration") or {}) if isinstance(ds.meta.get("registration"), dict) else {}
    cal = getattr(ds, "calibration", None)
    colour = ds.camera
    frames_what = None
    if cal is not None and reg.get("model") != "depth_to_colour":
        colour = cal.colour_camera
        frames_what = f"the depth camera, registration {reg.get('model', 'none')}"
    colour.to_json(path)
    out = {"colour": path, "colour_camera": colour.to_dict()}
    if colour != ds.camera:
        p = Path(path)
        fpath = str(p.with_name(p.stem + ".depth.json"))
        ds.camera.to_json(fpath)
        out.update(frames=fpath, frames_camera=ds.camera.to_dict(), frames_what=frames_what)
    if getattr(ds, "undistorter", None) is not None:
        out["note"] = ("the pinhole camera of the undistorted frames; a raw photo from this dataset carries lens "
                       "distortion (lens.coefficients): undistort it before using this camera")
    return out

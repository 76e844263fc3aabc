"""``iglnav render``'s job: colour (PNG) and expected depth (16-bit PNG, millimetres, 0 = invalid) of a Gaussian map
from one camera pose in the map's world (``--pose`` in the map's or the dataset's frame, or ``--frame N`` of the
map's trajectory.txt).

    >>> res = render_view(RenderJob(mapdir="m", camera="cam.json", out="view.png", frame=3).validate())
    >>> res["coverage"], res["depth_image"]
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from iglnav_geo.errors import ConfigError, DataError


@dataclass
class RenderJob:
    """What ``iglnav render`` was asked (option names as on the command line, in snake_case)."""
    mapdir: str
    camera: str
    out: str
    pose: Optional[str] = None
    frame: Optional[int] = None
    pose_frame: str = "map"
    depth_out: Optional[str] = None
    backend: str = "auto"
    depth_mode: str = "surface"
    background: str = "0,0,0"
    min_alpha: float = 0.5

    @property
    def ply(self) -> Path:
        mp = Path(self.mapdir)
        return mp / "map.ply" if mp.is_dir() else mp

    @property
    def depth_path(self) -> Path:
        out = Path(self.out)
        return Path(self.depth_out) if self.depth_out else out.with_name(out.stem + "_depth.png")

    @property
    def background_rgb(self) -> list:
        try:
            return [float(x) for x in self.background.split(",")]
        except ValueError:
            return []

    def validate(self) -> "RenderJob":
        """Every check that needs no work: the map file, the background, the outputs' names."""
        if not self.ply.is_file():
            raise DataError("map file not found", str(self.ply), "MAPDIR/map.ply (a 3DGS PLY) or a .ply file")
        bg = self.background_rgb
        if len(bg) != 3 or not all(0.0 <= x <= 1.0 for x in bg):
            raise ConfigError(f"background '{self.background}'", "--background", "three numbers r,g,b in [0, 1]")
        if not 0.0 <= self.min_alpha <= 1.0:
            raise ConfigError(f"min alpha {self.min_alpha}", "--min-alpha", "a number in [0, 1]")
        out_p = Path(self.out)
        if out_p.suffix.lower() not in (".png", ".jpg", ".jpeg"):
            raise ConfigError(f"output '{self.out}' has suffix '{out_p.suffix}'", "--out",
                              "a .png (or .jpg) file name")
        dep_p = self.depth_path
        if dep_p.suffix.lower() != ".png":
            raise ConfigError(f"depth output '{dep_p}' is not a .png", "--depth-out", "a .png file name (16-bit)")
        if dep_p.resolve() == out_p.resolve():
            raise ConfigError("colour and depth outputs are the same file", "--depth-out", "a different file name")
        return self


def render_view(job: RenderJob) -> dict:
    """Render, write the colour and depth images, return what ``--json`` prints (``n_visible`` 0: nothing of the
    map is in view, usually a pose in another world frame)."""
    from iglnav_geo.data.images import write_color, write_depth
    from iglnav_geo.gaussians.ply import load_ply
    from iglnav_geo.geometry.camera import Camera

    if job.backend == "gsplat":
        from iglnav_geo.render.gsplat_backend import available

        if not available():
            raise ConfigError("the gsplat backend needs CUDA and the gsplat package", "--backend gsplat",
                              "--backend auto, numba or torch on this machine")
    ply = job.ply
    T = render_pose(ply.parent, job.pose, job.frame, job.pose_frame)
    cam = Camera.from_json(job.camera)
    g = load_ply(ply)
    if len(g) == 0:
        raise DataError("map has no Gaussians", str(ply), "a map with at least one Gaussian")

    import torch

    from iglnav_geo.render import rasterize

    t0 = time.perf_counter()
    with torch.no_grad():
        rgb, depth, alpha, meta = rasterize(g.to_torch(), cam, torch.as_tensor(T, dtype=torch.float32),
                                            backend=job.backend, background=job.background_rgb,
                                            depth_mode=job.depth_mode)
    dt = time.perf_counter() - t0
    rgb8 = (rgb.clamp(0, 1).numpy() * 255.0 + 0.5).astype(np.uint8)
    a = alpha.numpy()
    d = np.where(a >= job.min_alpha, depth.numpy(), 0.0).astype(np.float32)
    out_p, dep_p = Path(job.out), job.depth_path
    write_color(out_p, rgb8)
    write_depth(dep_p, d, scale=1000.0)
    valid = d > 0
    return {
        "image": str(out_p), "depth_image": str(dep_p), "depth_scale": 1000.0, "map": str(ply),
        "camera": cam.to_dict(), "T_world_cam": T.tolist(), "backend": meta["backend"], "depth_mode": job.depth_mode,
        "n_gaussians": len(g),
        "n_visible": meta["n_visible"], "coverage": float((a >= job.min_alpha).mean()),
        "depth_range_m": [float(d[valid].min()), float(d[valid].max())] if valid.any() else None,
        "render_s": dt,
    }


def render_pose(mapdir: Path, pose: Optional[str], frame: Optional[int], pose_frame: str):
    """The camera-to-world pose in the map's world from ``--pose`` (map or dataset frame) or ``--frame``."""
    from iglnav_geo.data import load_pose_file

    if (pose is None) == (frame is None):
        raise ConfigError("give exactly one of --pose and --frame", "--pose / --frame",
                          "a pose file, or a line number of the map's trajectory.txt")
    if pose_frame not in ("map", "dataset"):
        raise ConfigError(f"unknown pose frame '{pose_frame}'", "--pose-frame", "map or dataset")
    if frame is not None:
        if pose_frame != "map":
            raise ConfigError("--frame poses are already in the map's world", "--pose-frame", "map with --frame")
        from iglnav_geo.data.poses import read_tum_trajectory

        traj = mapdir / "trajectory.txt"
        if not traj.is_file():
            raise DataError("map has no trajectory.txt", str(traj), "a map folder written by iglnav map")
        _, poses = read_tum_trajectory(traj)
        if not 0 <= frame < len(poses):
            raise ConfigError(f"--frame {frame} is not a line of the trajectory", str(traj),
                              f"0 <= N < {len(poses)} (its pose lines)")
        return poses[frame]
    T = load_pose_file(pose)
    if pose_frame == "dataset":
        cfg_file = mapdir / "config.json"
        try:
            A = np.asarray(json.loads(cfg_file.read_text())["T_world_dataset"], np.float64)
        except (OSError, ValueError, KeyError, TypeError):
            raise DataError("map does not record its world relative to the dataset's", str(cfg_file),
                            "a map written by this version of iglnav map (config.json with T_world_dataset)") from None
        if A.shape != (4, 4):
            raise DataError(f"T_world_dataset has shape {A.shape}", str(cfg_file), "a 4x4 matrix")
        T = A @ T
    return T

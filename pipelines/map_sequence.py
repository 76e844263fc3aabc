"""Runner: map an RGB-D sequence into ``DIR/map.ply``, ``embedding.npz``, ``trajectory.txt``, ``summary.json``.

Steps (kiss-icp style, the core object is :class:`iglnav_geo.gaussians.map.GaussianMap`):
  open the dataset -> pick frames -> poses (ground truth or KISS-ICP) -> integrate frame by frame -> save the map,
  the embedding, the trajectory, the resolved config and the summary.
"""
from __future__ import annotations

import resource
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Optional, Union

import numpy as np

from iglnav_geo.errors import ConfigError, DataError
from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig


@dataclass
class MapSequenceConfig:
    frames: str = ""             # START:STOP:STEP (empty: all)
    poses: str = "gt"            # "gt" | "kiss-icp" | "slam"
    format: Optional[str] = None  # dataset format override (auto-detected when None)
    resume: Optional[str] = None  # a map directory to continue from
    map: GaussianMapConfig = field(default_factory=GaussianMapConfig)


def peak_rss_mb() -> float:
    """Peak resident memory of this process (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def select_frames(ds, frames: str):
    from iglnav_geo.cli.common import parse_slice

    sl = parse_slice(frames or None)
    view = ds[sl]
    if len(view) == 0:
        raise ConfigError(f"frame range '{frames}' selects no frames of {len(ds)}", "--frames",
                          f"a range inside 0:{len(ds)}")
    return view


def sequence_poses(view, method: str) -> tuple[np.ndarray, Optional[dict]]:
    """``(N, 4, 4)`` camera-to-world poses of the selected frames, and (for odometry) its report: tracking health
    (ok / degraded / lost frames and stretches - never silent), seconds per frame, ATE against ground truth if any."""
    if method == "gt":
        if not view.has_poses:
            raise DataError("the dataset has no poses", "DATA", "a dataset with poses, or --poses slam")
        return np.asarray(view.poses(), np.float64), None
    if method in ("kiss-icp", "slam"):
        try:
            from iglnav_geo.odometry import run_odometry
        except ImportError:
            raise ConfigError("KISS-ICP odometry is not available in this build", "--poses",
                              "gt (iglnav_geo.odometry.run_odometry is missing)") from None
        # anchored at the first ground-truth pose when there is one (the map then lives in the dataset's z-up
        # world); otherwise the first camera is the world and the map's "auto" alignment finds gravity
        res = run_odometry(view, method=method, align_first_to="gt" if view.has_poses else None)
        poses = np.asarray(res.poses, np.float64)
        report = {"method": method, "seconds_per_frame": float(res.seconds_per_frame), **res.health_summary()}
        if res.slam is not None:
            report.update(keyframes=len(res.slam["keyframes"]), loop_closures=len(res.slam["loop_closures"]))
        if view.has_poses:
            from iglnav_geo.odometry import ate_rmse

            report["ate_rmse_m"] = ate_rmse(poses, np.asarray(view.poses(), np.float64))
        return poses, report
    raise ConfigError(f"unknown pose source '{method}'", "--poses", "gt, slam or kiss-icp")


def run(data: Union[str, Path], out: Union[str, Path], config: Optional[MapSequenceConfig] = None,
        progress: Optional[Callable] = None) -> dict:
    """Map ``data`` into ``out``; returns the summary (also written as ``out/summary.json``)."""
    from iglnav_geo.data import open_dataset, write_tum_trajectory
    from iglnav_geo.io_utils import atomic_write_json

    cfg = config or MapSequenceConfig()
    t_start = time.perf_counter()
    if cfg.map.torch_threads:
        import torch

        torch.set_num_threads(cfg.map.torch_threads)  # per-frame tensors are small: threads only add sync cost
    ds = open_dataset(data, format=cfg.format)
    view = select_frames(ds, cfg.frames)
    poses, odometry = sequence_poses(view, cfg.poses)
    gmap = GaussianMap.load(cfg.resume, cfg.map) if cfg.resume else GaussianMap(cfg.map)
    frame_times = []
    it = range(len(view))
    if progress is not None:
        it = progress(it, total=len(view), desc="mapping")
    for i in it:
        frame = view[i]
        frame.T_world_cam = poses[i]
        t0 = time.perf_counter()
        gmap.integrate(frame)
        frame_times.append(time.perf_counter() - t0)
    out = Path(out)
    paths = gmap.save(out)
    write_tum_trajectory(out / "trajectory.txt", view.timestamps(), poses)
    resolved = {"data": str(data), **asdict(cfg), "map": gmap.config.to_dict()}
    atomic_write_json(out / "config.json", resolved)
    seconds = time.perf_counter() - t_start
    emb = gmap.embedding()
    summary = {
        "frames": len(view),
        "gaussians": len(gmap),
        "seconds": seconds,
        "seconds_per_frame": float(np.mean(frame_times)),
        "median_integrate_seconds": float(np.median(frame_times)),
        "peak_rss_mb": peak_rss_mb(),
        "poses": cfg.poses,
        "odometry": odometry,
        "predictor": "trained" if getattr(gmap.predictor, "trained", False) else "untrained",
        "voxel_size": gmap.config.voxel_size,
        "stride": gmap.config.stride,
        "embedding_shape": list(emb["features"].shape),
        "alignment": gmap.align_info,
        "stats": dict(gmap.stats),
        "files": {k: str(v) for k, v in paths.items()} | {"trajectory": str(out / "trajectory.txt")},
    }
    atomic_write_json(out / "summary.json", summary)
    return summary

"""``iglnav odometry``'s job: the config (a file's over the defaults, then the options), the frames selected, the
run, and the files written beside the trajectory (STEM.odometry.json, STEM.png).

    >>> ds = select_frames("../shared/data/7scenes-redkitchen", None, None, "0:100", False)
    >>> summary, numbers = run_job(ds, data, "slam", odometry_config(None, None, None), "runs/traj.txt", False)
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

import numpy as np

from iglnav_geo.errors import ConfigError, DataError


def odometry_config(config: Optional[str], voxel_size: Optional[float], max_range: Optional[float]):
    """The OdometryConfig: the --config file's (YAML or JSON; a side file's "config" too) or the defaults, then
    --voxel-size and --max-range."""
    from iglnav_geo.config import load_config_file
    from iglnav_geo.odometry import OdometryConfig

    cfg = load_config_file(config, OdometryConfig) if config else OdometryConfig()
    if voxel_size is not None:
        if not voxel_size > 0:
            raise ConfigError(f"voxel size {voxel_size}", "--voxel-size", "a positive size in metres")
        cfg.kiss.voxel_size = voxel_size
    if max_range is not None:
        if not max_range > cfg.kiss.min_range:
            raise ConfigError(f"max range {max_range}", "--max-range", f"more than min range {cfg.kiss.min_range} m")
        cfg.kiss.max_range = max_range
    return cfg


def select_frames(data: str, format: Optional[str], ground_truth: Optional[str], frames: Optional[str],
                  align_first: bool):
    """The dataset's frames whose own numbers ``frames`` selects (at least 2)."""
    from iglnav_geo.data import open_dataset
    from iglnav_geo.data.selection import parse_slice
    from iglnav_geo.data.sevenscenes import reader_options

    ds = open_dataset(data, format=format, **reader_options(data, format, ground_truth=ground_truth))
    full = ds
    ds = ds.by_number(parse_slice(frames, "--frames"))
    if len(ds) < 2:
        nums = full.frame_numbers()
        raise DataError(f"{len(ds)} frame(s) selected" + (f" by '{frames}'" if frames else ""),
                        "--frames" if frames else data, f"at least 2 frames (the dataset's are numbered "
                        f"{nums.min()}..{nums.max()})" if len(nums) else "at least 2 frames")
    if align_first and not ds.has_poses:
        raise ConfigError("--align-first needs ground-truth poses", data, "a dataset with poses")
    return ds


def trajectory_kind(method: str, cfg) -> str:
    """What the written trajectory is: ``"batch-smoothed"`` (slam with ``SlamConfig.smooth``: every frame after
    the last pose-graph optimisation, smoothed over the frames on both sides, so not the poses tracking had
    online), ``"pose-graph"`` (slam unsmoothed: after the last optimisation) or ``"online"`` (as tracked)."""
    if method != "slam":
        return "online"
    return "batch-smoothed" if cfg.slam.smooth.enabled else "pose-graph"


def run_job(ds, data: str, method: str, cfg, out: str, align_first: bool,
            progress: Optional[Callable] = None) -> tuple:
    """Track ``ds``; write OUT (TUM), STEM.odometry.json and STEM.png. Returns (summary, {position: the
    dataset's own frame number})."""
    from iglnav_geo.data import write_tum_trajectory
    from iglnav_geo.io_utils import atomic_write_json
    from iglnav_geo.odometry import ate_rmse, path_length, rpe, run_odometry
    from iglnav_geo.pipelines.plots import odometry_plot

    res = run_odometry(ds, method=method, config=cfg, align_first_to="gt" if align_first else None,
                       progress=progress)
    write_tum_trajectory(out, res.timestamps, res.poses)
    summary = {"frames": len(ds), "method": method, "out": str(out), "ate_rmse_m": None, "rpe_m": None,
               "rpe_rad": None, "seconds_per_frame": res.seconds_per_frame, "path_length_m": path_length(res.poses),
               "tracking": res.health_summary(), "trajectory": trajectory_kind(method, res.config)}
    if ds.has_poses:
        gt = ds.poses()
        summary["ate_rmse_m"] = ate_rmse(res.poses, gt)
        summary["rpe_m"] = rpe(res.poses, gt, 1)
        summary["rpe_rad"] = rpe(res.poses, gt, 1, part="rot")
        summary["gt_path_length_m"] = path_length(gt)
        summary["ground_truth"] = ds.meta.get("ground_truth", {}).get("source", "dataset")
    side = Path(out).with_name(Path(out).stem + ".odometry.json")
    if res.slam is not None:
        summary["keyframes"] = len(res.slam["keyframes"])
        summary["loop_closures"] = len(res.slam["loop_closures"])
        summary["dense_edges"] = res.slam["counts"]["dense_edges"]  # keyframe-to-keyframe ICP edges kept
        summary["lost"] = res.slam["counts"]["lost"]                # frames that needed a relocalization ...
        summary["relocalized"] = res.slam["counts"]["relocalized"]  # ... and those it recovered
        summary["seconds_per_frame_median"] = res.slam["seconds_per_frame_median"]
        summary["cpu_seconds_per_frame_median"] = res.slam["cpu_seconds_per_frame_median"]  # load-independent
    num = dict(zip(ds.indices().tolist(), ds.frame_numbers().tolist()))  # position -> the dataset's own number
    atomic_write_json(side, {"summary": summary, "config": res.config.to_dict(), "slam": res.slam,
                             "frames": [{"index": int(i), "frame_number": int(num.get(int(i), i)),
                                         "timestamp": float(t), **h.to_dict()}
                                        for i, t, h in zip(res.indices, res.timestamps, res.health)]})
    summary["details"] = str(side)
    summary["plot"] = str(odometry_plot(Path(out).with_name(Path(out).stem + ".png"), res.poses,
                                        np.asarray(ds.poses()) if ds.has_poses else None, times=res.timestamps,
                                        flags=[h.status for h in res.health],
                                        title=f"{method} on {Path(data).name}"))
    return summary, num

"""``iglnav odometry DATA``: KISS-ICP / Open3D RGB-D / combined odometry or SLAM (tracking against the Gaussian map,
loop closures) -> TUM trajectory, health, keyframes and loops, ATE and RPE."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app


@app.command()
def odometry(
    data: str = typer.Argument(..., help="dataset folder (any format `iglnav info` reads)"),
    out: str = typer.Option(..., "--out", "-o", help="trajectory file to write (TUM: t tx ty tz qx qy qz qw)"),
    method: str = typer.Option("slam", "--method", "-m",
                                help="slam (default: best on unseen data) | kiss-icp | open3d | combined"),
    frames: Optional[str] = typer.Option(None, "--frames", help="START:STOP:STEP of the dataset's frames"),
    format: Optional[str] = typer.Option(None, "--format", "-f", help="skip auto-detection: the format name"),
    config: Optional[str] = typer.Option(None, "--config", help="odometry config file, YAML or JSON (any subset of "
                                         "the fields; the side file written next to --out works too)"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
    voxel_size: Optional[float] = typer.Option(None, "--voxel-size", help="KISS-ICP voxel (m), default 0.05"),
    max_range: Optional[float] = typer.Option(None, "--max-range", help="KISS-ICP max depth used (m), default 5"),
    align_first: bool = typer.Option(False, "--align-first",
                                     help="start at the first ground-truth pose instead of the identity"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    ground_truth: Optional[str] = typer.Option(None, "--ground-truth",
                                               help="7-Scenes: kinectfusion (default) | sfm (aligned pseudo GT)"),
) -> None:
    """Estimate camera poses from RGB-D frames; with ground truth, report ATE RMSE (SE(3)-aligned) and RPE.

    Writes OUT (TUM), OUT's stem + ".odometry.json" (resolved config, per-frame health, summary) and OUT's stem
    + ".png" (the path from above against the aligned ground truth, and the error over time).
    Tracking that degrades (weak geometry, low overlap, jumps, fast motion) is reported, frame by frame; with
    --method slam the side file also lists the keyframes, the verified loop closures and the optimisations.

    Example: iglnav odometry ../shared/data/7scenes-redkitchen --method kiss-icp --out runs/traj.txt --json
    """
    from pathlib import Path

    import numpy as np

    from iglnav_geo.cli.common import check_out_file, echo, load_config, parse_slice, print_json, progress, set_quiet
    from iglnav_geo.data import open_dataset, write_tum_trajectory
    from iglnav_geo.errors import ConfigError, DataError
    from iglnav_geo.io_utils import atomic_write_json
    from iglnav_geo.odometry import METHODS, OdometryConfig, ate_rmse, path_length, rpe, run_odometry

    set_quiet(quiet)
    if method not in METHODS:
        raise ConfigError(f"unknown method '{method}'", "--method", " or ".join(METHODS))
    check_out_file(out, "--out")
    cfg = load_config(config, OdometryConfig) or OdometryConfig()  # YAML or JSON; a side file's "config" too
    if voxel_size is not None:
        if not voxel_size > 0:
            raise ConfigError(f"voxel size {voxel_size}", "--voxel-size", "a positive size in metres")
        cfg.kiss.voxel_size = voxel_size
    if max_range is not None:
        if not max_range > cfg.kiss.min_range:
            raise ConfigError(f"max range {max_range}", "--max-range", f"more than min range {cfg.kiss.min_range} m")
        cfg.kiss.max_range = max_range
    from iglnav_geo.data.sevenscenes import reader_options

    ds = open_dataset(data, format=format, **reader_options(data, format, ground_truth=ground_truth))
    ds = ds.by_number(parse_slice(frames))
    if len(ds) < 2:
        raise DataError(f"{len(ds)} frame(s) selected", data, "at least 2 frames")
    if align_first and not ds.has_poses:
        raise ConfigError("--align-first needs ground-truth poses", data, "a dataset with poses")
    res = run_odometry(ds, method=method, config=cfg, align_first_to="gt" if align_first else None,
                       progress=lambda it: progress(it, total=len(ds), desc=f"odometry ({method})"))
    write_tum_trajectory(out, res.timestamps, res.poses)
    summary = {"frames": len(ds), "method": method, "out": str(out), "ate_rmse_m": None, "rpe_m": None,
               "rpe_rad": None, "seconds_per_frame": res.seconds_per_frame, "path_length_m": path_length(res.poses),
               "tracking": res.health_summary()}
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
    from iglnav_geo.pipelines.plots import odometry_plot

    summary["plot"] = str(odometry_plot(Path(out).with_name(Path(out).stem + ".png"), res.poses,
                                        np.asarray(ds.poses()) if ds.has_poses else None, times=res.timestamps,
                                        flags=[h.status for h in res.health],
                                        title=f"{method} on {Path(data).name}"))
    if json_out:
        print_json(summary)
        return
    tr = summary["tracking"]
    echo(f"Tracked {len(ds)} frames with {method} at {1000 * res.seconds_per_frame:.1f} ms per frame; the path is "
         f"{summary['path_length_m']:.2f} m long. Wrote {out}.")
    if summary["ate_rmse_m"] is not None:
        echo(f"Against ground truth: ATE RMSE {100 * summary['ate_rmse_m']:.2f} cm (SE(3)-aligned), "
             f"RPE {1000 * summary['rpe_m']:.1f} mm per frame.")
    else:
        echo("No ground truth, so ATE and RPE are not computed.")
    echo(f"Tracking is {tr['tracking']}: {tr['ok']} frames ok, {tr['degraded']} degraded, {tr['lost']} lost.")
    if tr["reasons"]:
        echo("  reason                 frames")
        for reason, count in sorted(tr["reasons"].items(), key=lambda kv: -kv[1]):
            echo(f"  {reason.replace('_', ' '):<22} {count:>6}")
    if tr["stretches"]:
        echo("  stretch (frames)       status")
        for st in tr["stretches"][:5]:
            a, b = num.get(st["first"], st["first"]), num.get(st["last"], st["last"])
            rng = f"{a}" if a == b else f"{a}..{b}"
            echo(f"  {rng:<22} {st['status']}")
        if len(tr["stretches"]) > 5:
            echo(f"  ... and {len(tr['stretches']) - 5} more (see {side})")

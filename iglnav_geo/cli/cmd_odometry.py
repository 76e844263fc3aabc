"""``iglnav odometry DATA``: KISS-ICP / Open3D RGB-D / combined odometry or SLAM (tracking against the Gaussian map,
loop closures) -> TUM trajectory, health, keyframes and loops, ATE and RPE."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app


@app.command()
def odometry(
    data: str = typer.Argument(..., help="dataset folder (any format `iglnav info` reads)"),
    out: str = typer.Option(..., "--out", "-o", help="trajectory file to write (TUM: t tx ty tz qx qy qz "
                                                     "qw); STEM.odometry.json and STEM.png go beside it"),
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
    from iglnav_geo.cli.common import check_out_file, print_json, progress, set_quiet
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.odometry import METHODS
    from iglnav_geo.pipelines.odometry_job import odometry_config, run_job, select_frames

    set_quiet(quiet)
    if method not in METHODS:
        raise ConfigError(f"unknown method '{method}'", "--method", " or ".join(METHODS))
    check_out_file(out, "--out")
    cfg = odometry_config(config, voxel_size, max_range)
    ds = select_frames(data, format, ground_truth, frames, align_first)
    summary, num = run_job(ds, data, method, cfg, out, align_first,
                           progress=lambda it: progress(it, total=len(ds), desc=f"odometry ({method})"))
    if json_out:
        print_json(summary)
        return
    _print_odometry(summary, num)


def _print_odometry(summary: dict, num: dict) -> None:
    from iglnav_geo.cli.common import echo

    side, out, method = summary["details"], summary["out"], summary["method"]
    tr = summary["tracking"]
    echo(f"Tracked {summary['frames']} frames with {method} at {1000 * summary['seconds_per_frame']:.1f} ms per "
         f"frame; the path is {summary['path_length_m']:.2f} m long. Wrote {out}.")
    kind = summary.get("trajectory")
    if kind == "batch-smoothed":
        echo("The written trajectory is batch-smoothed: every frame after the last pose-graph optimisation, "
             "smoothed over the frames on both sides (the poses tracking had online differ).")
    elif kind == "pose-graph":
        echo("The written trajectory is every frame after the last pose-graph optimisation (not smoothed).")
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

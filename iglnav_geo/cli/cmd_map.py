"""``iglnav map``: build an incremental 3D Gaussian map from an RGB-D sequence."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app


@app.command("map")
def map_cmd(
    ctx: typer.Context,
    data: str = typer.Argument(..., help="dataset folder or file (any format `iglnav info` knows)"),
    out: str = typer.Option(..., "--out", help="output folder: map.ply, embedding.npz, map_state.npz, trajectory.txt, "
                                                 "config.json, summary.json, preview.png"),
    frames: str = typer.Option("", "--frames", help="START:STOP:STEP of the dataset's own frame numbers "
                                                    "(default: all; a gap in the numbering selects nothing)"),
    poses: str = typer.Option("gt", "--poses", help="gt (the dataset's poses), slam (tracking against the map, "
                                                   "loop closures) or kiss-icp"),
    keep_lost: bool = typer.Option(False, "--keep-lost",
                                   help="with --poses kiss-icp or slam, also fuse frames its tracking reports lost "
                                        "(default: skip them, and say how many)"),
    fmt: Optional[str] = typer.Option(None, "--format", help="dataset format (default: detected)"),
    voxel: Optional[float] = typer.Option(None, "--voxel", help="voxel size in metres, one Gaussian per voxel "
                                                                "(default 0.02, or the resumed map's)"),
    stride: Optional[int] = typer.Option(None, "--stride", help="pixel subsampling: one Gaussian per STRIDE x "
                                                                "STRIDE block (default 4, or the resumed map's)"),
    max_gaussians: int = typer.Option(1_000_000, "--max-gaussians", help="memory budget (live Gaussians)"),
    weights: Optional[str] = typer.Option(None, "--weights",
                                          help="predictor weights: 'none' (geometric initialisation, the default), "
                                               "'default' (the shipped networks/weights/gaussian_predictor.pt) or "
                                               "a .pt file (default: none, or the resumed map's)"),
    align: str = typer.Option("auto", "--align", help="gravity alignment of the embedding: auto or world"),
    cell: Optional[float] = typer.Option(None, "--cell", help="embedding pillar cell size in metres (X, Y), "
                                                              "default 0.10"),
    z_bin: Optional[float] = typer.Option(None, "--z-bin", help="embedding height bin in metres, default 0.10"),
    resume: Optional[str] = typer.Option(None, "--resume",
                                         help="continue a saved map (its folder) with more frames of the same "
                                              "dataset; other voxel, stride, weights or embedding settings are "
                                              "refused"),
    polish: int = typer.Option(0, "--polish", help="appearance: EPOCHS of photometric polish of the map's "
                                                   "colours and opacities against up to 20 of its frames after "
                                                   "mapping (renders closer to real photos; default 0: none)"),
    json_out: bool = typer.Option(False, "--json", help="print the summary as JSON"),
    registration: Optional[str] = typer.Option(None, "--registration",
                                               help="7-Scenes: colour_to_depth (default) | depth_to_colour | none"),
    calibration: Optional[str] = typer.Option(None, "--calibration", help="7-Scenes: colour-calibration JSON"),
    ground_truth: Optional[str] = typer.Option(None, "--ground-truth", help="7-Scenes: kinectfusion | sfm"),
    config_file: Optional[str] = typer.Option(None, "--config", help="map config file (YAML or JSON): the fields "
                                              "of config.json (frames, poses, map: {voxel_size, stride, ...}); "
                                              "options given here win"),
    rerun: Optional[str] = typer.Option(None, "--rerun", help="also log frames, the growing map and the path to "
                                        "FILE.rrd for the rerun viewer (pip install -e '.[viz]')"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Map an RGB-D sequence into a 3D Gaussian map (standard 3DGS PLY) and its pillar-grid embedding.

    Writes OUT/map.ply (standard 3DGS PLY), embedding.npz (the pillar grid the coarse search reads),
    map_state.npz (per-Gaussian fusion weights: what --resume continues from), trajectory.txt (TUM), config.json
    (the resolved config: give it back with --config), summary.json and preview.png (the map seen from above, with
    the camera path).

    Example: iglnav map ../shared/data/7scenes-redkitchen --frames 0:300:3 --out m

    Example (continue it): iglnav map ../shared/data/7scenes-redkitchen --frames 150:300:3 --resume m --out m2

    Example (settings from a file): iglnav map DATA --config map.yaml --out m, with map.yaml holding
    "map: {voxel_size: 0.01, stride: 2}"
    """
    from iglnav_geo.cli.common import check_out_dir, check_rerun_path, given, load_config, print_json, progress
    from iglnav_geo.cli.common import set_quiet
    from iglnav_geo.pipelines.map_job import map_config
    from iglnav_geo.pipelines.map_sequence import MapSequenceConfig, run

    set_quiet(quiet)
    check_rerun_path(rerun)
    file_cfg = load_config(config_file, MapSequenceConfig, provenance=("data", "data_format", "T_world_dataset"))
    cfg = map_config(ctx.params, {n for n in ctx.params if given(ctx, n)}, file_cfg)
    check_out_dir(out, "--out")
    summary = run(data, out, cfg, progress=progress, rerun=rerun)
    if json_out:
        print_json(summary)
        return
    _print_map(summary, out, cfg.resume, cfg.keep_lost, rerun)


def _print_map(summary: dict, out: str, resume, keep_lost: bool, rerun) -> None:
    from iglnav_geo.cli.common import echo

    resumed = (f" (resumed {resume}: {summary['gaussians_before']} Gaussians before, {summary['frames_in_map']} "
               "frames in the map now)" if resume else "")
    echo(f"Mapped {summary['frames']} frames into {summary['gaussians']} Gaussians{resumed} in "
         f"{summary['seconds']:.1f} s ({summary['median_integrate_seconds'] * 1000:.0f} ms per frame median, "
         f"peak memory {summary['peak_rss_mb']:.0f} MB, {summary['predictor']} predictor).")
    odo = summary.get("odometry")
    if odo:
        ate = f"; ATE {100 * odo['ate_rmse_m']:.1f} cm against ground truth" if "ate_rmse_m" in odo else ""
        echo(f"Odometry ({odo['method']}) tracked {odo['ok']} frames well, {odo['degraded']} degraded and lost "
             f"{odo['lost']}{ate}.")
    if summary["skipped_lost"]:
        echo(f"Skipped {summary['skipped_lost']} frame(s) that odometry lost: "
             f"{', '.join(map(str, summary['skipped_lost_frames'][:10]))} (--keep-lost fuses them).")
    elif keep_lost and odo and odo["lost"]:
        echo(f"Fused the {odo['lost']} lost frame(s) anyway (--keep-lost).")
    if summary["resume_unchecked"]:
        echo(f"Note: the resumed map does not record its {' and '.join(summary['resume_unchecked'])}, so they "
             "were not checked against this run.")
    echo(f"Wrote {out}/map.ply, embedding.npz (grid {' x '.join(map(str, summary['embedding_shape']))}), "
         "map_state.npz, trajectory.txt, config.json, summary.json and preview.png (top view)"
         + (f"; rerun log {rerun}." if rerun else "."))


train_app = typer.Typer(
    help="Train networks on simulator data.\n\nExample: iglnav train gaussians --steps 2000 --minutes 50",
    no_args_is_help=True)
app.add_typer(train_app, name="train")


def _default_weights_out() -> str:
    import time

    return f"runs/weights/gaussian_predictor-{time.strftime('%Y%m%d-%H%M%S')}.pt"


@train_app.command("gaussians")
def train_gaussians_cmd(
    ctx: typer.Context,
    out: Optional[str] = typer.Option(None, "--out",
                                      help="weights file to write (.pt; default: a new "
                                           "runs/weights/gaussian_predictor-DATE-TIME.pt, never the shipped file)"),
    steps: int = typer.Option(2000, "--steps", help="optimisation steps (one simulated view triple each)"),
    minutes: float = typer.Option(50.0, "--minutes", help="stop after this many minutes"),
    scenes: str = typer.Option("101,102,103,104", "--scenes", help="builtin apartment seeds, comma separated"),
    seed: int = typer.Option(0, "--seed", help="random seed"),
    lr: float = typer.Option(1e-3, "--lr", help="Adam learning rate"),
    json_out: bool = typer.Option(False, "--json", help="print the training summary as JSON"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
    config_file: Optional[str] = typer.Option(None, "--config", help="training config file, YAML or JSON "
                                              "(TrainConfig fields: width, height, context, lambda_ssim, ...); "
                                              "options given here win"),
) -> None:
    """Train the Gaussian predictor's residual heads on simulator sequences (rendering loss: L1 + SSIM + depth).

    Example: iglnav train gaussians --steps 2000 --minutes 50 --out runs/weights/predictor.pt
    (then: iglnav map DATA --weights runs/weights/predictor.pt --out m)
    """
    import sys

    from iglnav_geo.cli.common import check_out_file, echo, print_json, progress, set_quiet

    set_quiet(quiet)
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.pipelines.train_gaussians import TrainConfig, train

    out = out or _default_weights_out()
    check_out_file(out, "--out", (".pt", ".pth"))
    try:
        seeds = tuple(int(s) for s in scenes.split(",") if s.strip())
    except ValueError:
        raise ConfigError(f"scene list '{scenes}' is not integers", "--scenes", "comma-separated seeds") from None
    if steps < 1 or minutes <= 0 or not seeds:
        raise ConfigError("nothing to train", "--steps/--minutes/--scenes", "steps >= 1, minutes > 0, a scene")
    if not lr > 0:
        raise ConfigError(f"learning rate {lr:g}", "--lr", "a positive number")
    cmd = "iglnav " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["train"] else "iglnav train gaussians"
    from dataclasses import replace

    from iglnav_geo.cli.common import given, load_config

    base = load_config(config_file, TrainConfig) or TrainConfig()
    over = {field: value for option, field, value in (
        ("scenes", "scenes", seeds), ("steps", "steps", steps), ("minutes", "max_minutes", minutes),
        ("seed", "seed", seed), ("lr", "lr", lr)) if config_file is None or given(ctx, option)}
    cfg = replace(base, **over, out=out, extra={"command": cmd})
    meta = train(cfg, progress=progress, log=lambda m: sys.stderr.write(m + "\n"))
    if json_out:
        print_json(meta)
    else:
        echo(f"Trained {meta['steps_done']} steps in {meta['seconds'] / 60:.1f} min: train PSNR "
             f"{meta['train_psnr_last']:.2f} dB against {meta['train_psnr_base_last']:.2f} dB for the geometric "
             f"base. Wrote {out}; use it with iglnav map --weights {out}.")

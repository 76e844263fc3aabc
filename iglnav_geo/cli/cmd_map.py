"""``iglnav map``: build an incremental 3D Gaussian map from an RGB-D sequence."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app


@app.command("map")
def map_cmd(
    data: str = typer.Argument(..., help="dataset folder or file (any format `iglnav info` knows)"),
    out: str = typer.Option(..., "--out", help="output folder: map.ply, embedding.npz, trajectory.txt, summary.json"),
    frames: str = typer.Option("", "--frames", help="START:STOP:STEP frame range (default: all)"),
    poses: str = typer.Option("gt", "--poses", help="gt (the dataset's poses), slam (tracking against the map, loop closures) or kiss-icp"),
    fmt: Optional[str] = typer.Option(None, "--format", help="dataset format (default: detected)"),
    voxel: float = typer.Option(0.02, "--voxel", help="voxel size in metres (one Gaussian per voxel)"),
    stride: int = typer.Option(4, "--stride", help="pixel subsampling: one Gaussian per STRIDE x STRIDE block"),
    max_gaussians: int = typer.Option(1_000_000, "--max-gaussians", help="memory budget (live Gaussians)"),
    weights: str = typer.Option("none", "--weights",
                                help="predictor weights: 'none' (geometric initialisation), 'default' (the shipped "
                                     "networks/weights/gaussian_predictor.pt) or a .pt file"),
    align: str = typer.Option("auto", "--align", help="gravity alignment of the embedding: auto or world"),
    cell: float = typer.Option(0.10, "--cell", help="embedding pillar cell size in metres (X, Y)"),
    z_bin: float = typer.Option(0.10, "--z-bin", help="embedding height bin in metres"),
    resume: Optional[str] = typer.Option(None, "--resume", help="continue a saved map (its folder)"),
    json_out: bool = typer.Option(False, "--json", help="print the summary as JSON"),
) -> None:
    """Map an RGB-D sequence into a 3D Gaussian map (standard 3DGS PLY) and its pillar-grid embedding.

    Example: iglnav map ../shared/data/7scenes-redkitchen --frames 0:300:3 --out m
    """
    from iglnav_geo.cli.common import echo, print_json, progress
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.gaussians.embedding import PillarGridConfig
    from iglnav_geo.gaussians.map import GaussianMapConfig
    from iglnav_geo.pipelines.map_sequence import MapSequenceConfig, run

    if poses not in ("gt", "kiss-icp", "slam"):
        raise ConfigError(f"unknown pose source '{poses}'", "--poses", "gt, slam or kiss-icp")
    mcfg = GaussianMapConfig(voxel_size=voxel, stride=stride, max_gaussians=max_gaussians,
                             weights=None if weights.lower() == "none" else weights, align=align,
                             embedding=PillarGridConfig(cell_size=cell, z_bin=z_bin)).validate()
    cfg = MapSequenceConfig(frames=frames, poses=poses, format=fmt, resume=resume, map=mcfg)
    summary = run(data, out, cfg, progress=progress)
    if json_out:
        print_json(summary)
    else:
        echo(f"mapped {summary['frames']} frames into {summary['gaussians']} Gaussians in "
             f"{summary['seconds']:.1f} s ({summary['median_integrate_seconds'] * 1000:.0f} ms/frame median, "
             f"peak {summary['peak_rss_mb']:.0f} MB, {summary['predictor']} predictor)")
        odo = summary.get("odometry")
        if odo:
            ate = f", ATE {100 * odo['ate_rmse_m']:.1f} cm vs ground truth" if "ate_rmse_m" in odo else ""
            echo(f"odometry {odo['method']}: tracking {odo['tracking']} ({odo['ok']} ok, {odo['degraded']} degraded, "
                 f"{odo['lost']} lost frames){ate}")
        echo(f"wrote {out}/map.ply, embedding.npz {tuple(summary['embedding_shape'])}, trajectory.txt, summary.json")


train_app = typer.Typer(help="Train networks on simulator data.", no_args_is_help=True)
app.add_typer(train_app, name="train")


@train_app.command("gaussians")
def train_gaussians_cmd(
    out: str = typer.Option("networks/weights/gaussian_predictor.pt", "--out", help="weights file to write"),
    steps: int = typer.Option(2000, "--steps", help="optimisation steps (one simulated view triple each)"),
    minutes: float = typer.Option(50.0, "--minutes", help="stop after this many minutes"),
    scenes: str = typer.Option("101,102,103,104", "--scenes", help="builtin apartment seeds, comma separated"),
    seed: int = typer.Option(0, "--seed", help="random seed"),
    lr: float = typer.Option(1e-3, "--lr", help="Adam learning rate"),
    json_out: bool = typer.Option(False, "--json", help="print the training summary as JSON"),
) -> None:
    """Train the Gaussian predictor's residual heads on simulator sequences (rendering loss: L1 + SSIM + depth).

    Example: iglnav train gaussians --steps 2000 --minutes 50 --out networks/weights/gaussian_predictor.pt
    """
    import sys

    from iglnav_geo.cli.common import echo, print_json, progress
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.pipelines.train_gaussians import TrainConfig, train

    try:
        seeds = tuple(int(s) for s in scenes.split(",") if s.strip())
    except ValueError:
        raise ConfigError(f"scene list '{scenes}' is not integers", "--scenes", "comma-separated seeds") from None
    if steps < 1 or minutes <= 0 or not seeds:
        raise ConfigError("nothing to train", "--steps/--minutes/--scenes", "steps >= 1, minutes > 0, a scene")
    cmd = "iglnav " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["train"] else "iglnav train gaussians"
    cfg = TrainConfig(scenes=seeds, steps=steps, max_minutes=minutes, seed=seed, lr=lr, out=out,
                      extra={"command": cmd})
    meta = train(cfg, progress=progress, log=lambda m: sys.stderr.write(m + "\n"))
    if json_out:
        print_json(meta)
    else:
        echo(f"trained {meta['steps_done']} steps in {meta['seconds'] / 60:.1f} min; train PSNR "
             f"{meta['train_psnr_last']:.2f} dB vs geometric base {meta['train_psnr_base_last']:.2f} dB; wrote {out}")

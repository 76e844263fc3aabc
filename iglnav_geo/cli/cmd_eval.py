"""``iglnav eval-localization`` (goal localization on recorded data or simulator episodes) and
``iglnav localize-coarse`` (the coarse 5-DoF search of one goal photo in a saved map)."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app
from iglnav_geo.pipelines.localization_jobs import coarse_options


@app.command("eval-localization")
def eval_localization_cmd(
    ctx: typer.Context,
    data: Optional[str] = typer.Argument(None, help="recorded RGB-D data with poses (any format `iglnav info` "
                                                    "knows); leave out with --episodes"),
    out: str = typer.Option(..., "--out", help="results JSON R.json: summary + per-goal rows; "
                                                  "R.cdf.png (error CDFs) and, for fine / full, R.goals/ "
                                                  "(a picture per goal) go beside it"),
    map_frames: str = typer.Option("0:300:3", "--map-frames", help="START:STOP:STEP frames that build the map"),
    goal_frames: str = typer.Option("5:300:20", "--goal-frames", help="START:STOP:STEP frames used as goals"),
    exclude_window: int = typer.Option(10, "--exclude-window", help="also keep the W frames on each side of a "
                                                                    "goal out of the map"),
    stage: str = typer.Option("coarse", "--stage", help="coarse | fine | full"),
    episodes: Optional[str] = typer.Option(None, "--episodes", help="simulator episodes (.json[.gz]) instead of "
                                                                    "DATA"),
    level: int = typer.Option(2, "--level", help="icosphere level g of the directions (1..4)"),
    pitch_band: str = typer.Option("-40:40", "--pitch-band", help="LO:HI degrees of the directions kept"),
    voxel: float = typer.Option(0.2, "--voxel", help="search voxel in metres"),
    kernel_size: int = typer.Option(27, "--kernel-size", help="L: kernels are L x L x L voxels (odd)"),
    variant: str = typer.Option("voxel", "--variant", help="voxel (3-D correlation) or pillar (2-D, height in "
                                                           "channels)"),
    weights: str = typer.Option("default", "--weights", help="coarse heads: default (shipped), none (untrained) "
                                                             "or a .pt file"),
    no_goal_depth: bool = typer.Option(False, "--no-goal-depth", help="goals without depth (coarse: the view search "
                                       "over the map's colours; fine: PnP on rendered depth)"),
    no_goal_intrinsics: bool = typer.Option(False, "--no-goal-intrinsics",
                                            help="goals without intrinsics (HFOV hypotheses)"),
    threads: int = typer.Option(2, "--threads", help="torch threads"),
    map_cache: Optional[str] = typer.Option(None, "--map-cache", help="folder to keep / reuse each goal's map "
                                                                      "embedding (recorded data)"),
    init: Optional[str] = typer.Option(None, "--init", help="fine stage start: perturb:<m>m,<deg>deg, a seeded "
                                                            "perturbation of the true pose (default for --stage "
                                                            "fine: perturb:0.5m,20deg), or stopper (episodes: "
                                                            "where the stopper first fires on the oracle path)"),
    seed: int = typer.Option(0, "--seed", help="seed of the --init perturbations"),
    matcher: str = typer.Option("orb", "--matcher", help="fine stage matcher: orb | sift"),
    map_voxel: Optional[float] = typer.Option(None, "--map-voxel", help="map voxel in metres (default: the map's; "
                                                                        "fine / full: 0.01)"),
    map_stride: Optional[int] = typer.Option(None, "--map-stride", help="map pixel stride (default: the map's; "
                                                                        "fine / full: 2)"),
    goal_source: str = typer.Option("frame", "--goal-source", help="frame (the reader's frame), colour (the "
                                                                   "colour photo with its own camera and pose, "
                                                                   "where the reader has one) or freeview (that "
                                                                   "photo cropped to 60-70% of its view at a random "
                                                                   "place, resized, its depth re-projected, with the "
                                                                   "crop's own camera)"),
    registration: Optional[str] = typer.Option(None, "--registration",
                                               help="7-Scenes: colour_to_depth (default) | depth_to_colour | none"),
    calibration: Optional[str] = typer.Option(None, "--calibration", help="7-Scenes: colour-calibration JSON"),
    ground_truth: Optional[str] = typer.Option(None, "--ground-truth",
                                               help="7-Scenes: kinectfusion (default) | sfm (aligned pseudo GT)"),
    json_out: bool = typer.Option(False, "--json", help="print the summary as JSON"),
    config_file: Optional[str] = typer.Option(None, "--config", help="evaluation config file, YAML or JSON (the "
                                              "fields of R.json's \"config\": map_frames, stage, coarse: {...}, "
                                              "map: {...}, options: {...}); options given here win"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Localize goal photos in a map built from the other frames and compare with their true poses.

    Example: iglnav eval-localization ../shared/data/7scenes-redkitchen --map-frames 0:300:3
    --goal-frames 5:300:20 --exclude-window 10 --stage coarse --out r.json

    Fine: iglnav eval-localization ../shared/data/7scenes-redkitchen --stage fine --init perturb:0.5m,20deg
    [--no-goal-depth] --out R.json (R.json: summary, baseline = pycolmap on the first matches, goals)

    Also writes R.cdf.png (error CDFs; fine / full: ours beside the baseline) and, for fine / full, R.goals/
    (per goal: the photo beside the map's render at the pose found). notebooks/localization_error.ipynb reads R.json.
    """
    from iglnav_geo.cli.common import given, load_config, print_json, progress, set_quiet
    from iglnav_geo.pipelines.eval_localization import EvalConfig
    from iglnav_geo.pipelines.localization_jobs import eval_config, run_eval

    set_quiet(quiet)
    file_cfg = load_config(config_file, EvalConfig, provenance=("data", "episodes"))
    cfg = eval_config(ctx.params, {n for n in ctx.params if given(ctx, n)}, file_cfg)
    res = run_eval(data, episodes, out, cfg, progress)
    if json_out:
        print_json({k: res[k] for k in ("summary", "baseline") if k in res})
    else:
        _print_eval(res, cfg.stage, no_goal_depth, out)


def _print_eval(res: dict, stage: str, no_goal_depth: bool, out: str) -> None:
    from iglnav_geo.cli.common import echo

    s = res["summary"]
    if stage in ("fine", "full"):
        b = res["baseline"]

        def fmt(d):
            mt, mr = d["median_translation_cm"], d["median_rotation_deg"]
            return (f"median {'-' if mt is None else f'{mt:.2f}'} cm / {'-' if mr is None else f'{mr:.2f}'} deg, "
                    f"within 5 cm 5 deg {100 * d['recall_5cm_5deg']:.0f}%, within 2 cm 2 deg "
                    f"{100 * d['recall_2cm_2deg']:.0f}%, {d['seconds_per_goal']:.2f} s per goal")

        echo(f"{s['goals']} goals ({stage}, {'no ' if no_goal_depth else ''}goal depth): {fmt(s)}")
        echo(f"baseline (pycolmap on the first matches): {fmt(b)}")
        echo(f"wrote {out}")
    else:
        echo(f"{s['goals']} goals ({stage}): top-1 within 1 m {100 * s['recall_1m']:.0f}%, within 1 m and 30 deg "
             f"{100 * s['recall_1m_30deg']:.0f}%, top-5 within 1 m {100 * s['top5_recall_1m']:.0f}%; median error "
             f"{s['median_position_error_m']:.2f} m / {s['median_direction_error_deg']:.1f} deg, "
             f"{s['seconds_per_goal']:.2f} s per goal")
        echo(f"wrote {out}")


@app.command("localize-coarse")
def localize_coarse_cmd(
    ctx: typer.Context,
    map_dir: str = typer.Argument(..., help="a map folder written by `iglnav map` (needs embedding.npz)"),
    goal_rgb: str = typer.Option(..., "--goal-rgb", help="goal photo (PNG/JPEG)"),
    out: str = typer.Option(..., "--out", help="candidates JSON to write: top-k candidates, the BEV score map"),
    goal_depth: Optional[str] = typer.Option(None, "--goal-depth", help="goal depth: 16-bit PNG mm or .npy m"),
    goal_camera: Optional[str] = typer.Option(None, "--goal-camera", help="goal intrinsics JSON"),
    goal_hfov: Optional[float] = typer.Option(None, "--goal-hfov", help="goal horizontal FOV in degrees (no "
                                                                        "intrinsics)"),
    level: int = typer.Option(2, "--level", help="icosphere level g (1..4)"),
    pitch_band: str = typer.Option("-40:40", "--pitch-band", help="LO:HI degrees"),
    voxel: float = typer.Option(0.2, "--voxel", help="search voxel in metres"),
    kernel_size: int = typer.Option(27, "--kernel-size", help="L (odd)"),
    variant: str = typer.Option("voxel", "--variant", help="voxel or pillar"),
    weights: str = typer.Option("default", "--weights", help="coarse heads: default, none or a .pt file"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
    config_file: Optional[str] = typer.Option(None, "--config", help="coarse config file, YAML or JSON "
                                              "(CoarseConfig fields: level, voxel, free_margin, top_k, ...); "
                                              "options given here win"),
) -> None:
    """Coarse 5-DoF search of one goal photo in a saved map: top-k candidates and the BEV score map.

    Example: iglnav localize-coarse m --goal-rgb goal.jpg --goal-depth goal.png --goal-camera cam.json --out c.json
    """
    import math

    from iglnav_geo.cli.common import echo, given, load_config, print_json
    from iglnav_geo.localize.coarse import CoarseConfig
    from iglnav_geo.pipelines.localization_jobs import coarse_job

    opts = coarse_options(level, pitch_band, voxel, kernel_size, variant)
    file_cfg = load_config(config_file, CoarseConfig)
    if file_cfg is not None:
        names = {"level": "level", "pitch_band": "pitch_band_deg", "voxel": "voxel", "kernel_size": "kernel_size",
                 "variant": "variant"}
        opts = {**file_cfg.to_dict(), **{f: opts[f] for o, f in names.items() if given(ctx, o)}}
        opts.pop("predictor_weights", None)
    result, res = coarse_job(map_dir, (goal_rgb, goal_depth, goal_camera, goal_hfov), opts, weights, out)
    if json_out:
        print_json({k: v for k, v in result.items() if k != "bev_score"})
    else:
        for c in res.candidates:
            echo(f"({c.x:.2f}, {c.y:.2f}, {c.z:.2f}) m, pitch {math.degrees(c.pitch):.0f} deg, yaw "
                 f"{math.degrees(c.yaw):.0f} deg, score {c.score:.3f}")
        echo(f"{len(res.candidates)} candidates in {res.seconds:.2f} s; wrote {out}")


from iglnav_geo.cli.cmd_map import train_app  # noqa: E402  (the `iglnav train` group lives with `iglnav map`)


@train_app.command("coarse")
def train_coarse_cmd(
    ctx: typer.Context,
    out: Optional[str] = typer.Option(None, "--out", help="weights file to write (.pt; default: a new "
                                      "runs/weights/coarse_heads-DATE-TIME.pt, never the shipped file)"),
    steps: int = typer.Option(300, "--steps", help="optimisation steps (one goal each)"),
    minutes: float = typer.Option(12.0, "--minutes", help="stop after this many minutes (data included)"),
    scenes: str = typer.Option("101,102", "--scenes", help="builtin apartment seeds, comma separated"),
    goals: int = typer.Option(30, "--goals", help="goal cameras per scene"),
    level: int = typer.Option(1, "--level", help="icosphere level of the training directions"),
    seed: int = typer.Option(0, "--seed", help="random seed"),
    threads: int = typer.Option(2, "--threads", help="torch threads"),
    json_out: bool = typer.Option(False, "--json", help="print the training summary as JSON"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
    config_file: Optional[str] = typer.Option(None, "--config", help="training config file, YAML or JSON "
                                              "(TrainCoarseConfig fields: scenes, goals_per_scene, lr, "
                                              "focal_gamma, ...); options given here win"),
) -> None:
    """Train the coarse search's projections f1, f2 on simulator apartments (focal + cross-entropy loss).

    Example: iglnav train coarse --steps 300 --minutes 12 --out runs/weights/coarse.pt
    (then: iglnav eval-localization DATA --weights runs/weights/coarse.pt ...; the shipped heads are
    networks/weights/coarse_heads.pt)
    """
    import time

    from iglnav_geo.cli.common import check_out_file, echo, print_json, progress, set_quiet
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.pipelines.train_coarse import TrainCoarseConfig, run

    set_quiet(quiet)
    out = out or f"runs/weights/coarse_heads-{time.strftime('%Y%m%d-%H%M%S')}.pt"
    check_out_file(out, "--out", (".pt", ".pth"))

    try:
        seeds = tuple(int(s) for s in scenes.split(","))
    except ValueError:
        raise ConfigError(f"scenes '{scenes}'", "--scenes", "comma-separated integers") from None
    if steps < 1 or minutes <= 0 or goals < 1 or not 1 <= level <= 4:
        raise ConfigError("steps, minutes, goals or level out of range", "--steps/--minutes/--goals/--level",
                          "steps >= 1, minutes > 0, goals >= 1, level in 1..4")
    from pathlib import Path

    from dataclasses import replace

    from iglnav_geo.cli.common import given, load_config

    tcfg = load_config(config_file, TrainCoarseConfig) or TrainCoarseConfig()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    over = {field: value for option, field, value in (
        ("scenes", "scenes", seeds), ("goals", "goals_per_scene", goals), ("level", "level", level),
        ("steps", "steps", steps), ("minutes", "minutes", minutes), ("seed", "seed", seed),
        ("threads", "threads", threads)) if config_file is None or given(ctx, option)}
    res = run(out, replace(tcfg, **over), progress=progress)
    if json_out:
        print_json(res)
    else:
        echo(f"trained {res['steps']} steps on {res['goals']} goals in {res['seconds'] / 60:.1f} min: loss "
             f"{res['loss_first']:.3f} -> {res['loss_last']:.3f}, train top-1 {res['train_top1_first']:.2f} -> "
             f"{res['train_top1_last']:.2f}; wrote {res['out']}")

"""``iglnav localize MAPDIR --goal-rgb IMG [--goal-depth IMG] [--goal-camera CAM | --goal-hfov DEG] [--init POSE]
--out pose.json``: the 6-DoF pose of a goal photo in a saved map (coarse search, then fine; or fine from --init)."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app
from iglnav_geo.pipelines.localization_jobs import read_goal  # noqa: F401  (run-robot, localize-coarse)


@app.command()
def localize(
    ctx: typer.Context,
    map_dir: str = typer.Argument(..., help="a map folder written by `iglnav map` (map.ply; embedding.npz "
                                            "without --init)"),
    goal_rgb: str = typer.Option(..., "--goal-rgb", help="goal photo (PNG/JPEG)"),
    out: str = typer.Option(..., "--out", help="pose JSON to write; the picture goes beside it as <stem>.png"),
    goal_depth: Optional[str] = typer.Option(None, "--goal-depth", help="goal depth: 16-bit PNG in mm (0 invalid) "
                                                                        "or float32 .npy in metres"),
    goal_camera: Optional[str] = typer.Option(None, "--goal-camera", help='goal intrinsics JSON {"width", '
                                                                          '"height", "fx", "fy", "cx", "cy"}'),
    goal_hfov: Optional[float] = typer.Option(None, "--goal-hfov", help="goal horizontal FOV in degrees, a hint "
                                                                        "when the intrinsics are unknown (the "
                                                                        "focal is refined)"),
    init: Optional[str] = typer.Option(None, "--init", help="initial camera-to-world POSE (4x4 text or one TUM "
                                                            "line): fine stage only, no coarse search"),
    matcher: str = typer.Option("orb", "--matcher", help="orb | sift"),
    polish: bool = typer.Option(False, "--polish", help="photometric + depth polish at the end (kept only when "
                                                        "it lowers the match error)"),
    candidates: int = typer.Option(3, "--candidates", help="coarse candidates tried by the fine stage"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
    config_file: Optional[str] = typer.Option(None, "--config", help="localize config file, YAML or JSON (fine: "
                                              "{FineConfig fields}, coarse: {CoarseConfig fields}, "
                                              "max_candidates; pose.json's \"config\" works too); options "
                                              "given here win"),
    rerun: Optional[str] = typer.Option(None, "--rerun", help="also log the map, the coarse activation, the starts "
                                        "tried and the goal camera found to FILE.rrd (pip install -e '.[viz]')"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Localize a goal photo in a map: its camera-to-world pose, or "not_localized" with the reason.

    Example: iglnav localize runs/map --goal-rgb goal.jpg --goal-depth goal_depth.png --goal-camera cam.json
    --init guess.txt --out pose.json
    """
    from iglnav_geo.cli.common import check_rerun_path, given, load_config, print_json, progress, set_quiet
    from iglnav_geo.pipelines.localize_goal import LocalizeConfig
    from iglnav_geo.pipelines.localization_jobs import LocalizeJob, localize_config

    set_quiet(quiet)
    check_rerun_path(rerun)
    file_cfg = load_config(config_file, LocalizeConfig)
    job = LocalizeJob(map_dir, (goal_rgb, goal_depth, goal_camera, goal_hfov), init, out, candidates)
    cfg = localize_config({"matcher": matcher, "polish": polish}, candidates, file_cfg, config_file,
                          {n for n in ctx.params if given(ctx, n)})
    res = job.run(cfg, progress, rerun)
    if json_out:
        print_json({k: v for k, v in res.items() if k not in ("iterations", "config")})
        return
    _print_pose(res, out)


def _print_pose(res: dict, out: str) -> None:
    from pathlib import Path

    from iglnav_geo.cli.common import echo

    last = res["iterations"][-1] if res["iterations"] else {}
    n_inl = last.get("ransac_inliers", last.get("pnp_inliers", 0))
    if res["status"] == "localized":
        t = res["T_world_cam"]
        echo(f"localized: camera at ({t[0][3]:.3f}, {t[1][3]:.3f}, {t[2][3]:.3f}) m, confidence "
             f"{res['confidence']:.2f}, {n_inl} inlier matches, {len(res['iterations'])} iterations, "
             f"{res['timings']['total_s']:.1f} s")
    else:
        echo(f"not localized: {res['reason']} ({res['timings']['total_s']:.1f} s)")
    echo(f"wrote {Path(out)}" + (f" and {res['picture']}" if res["picture"] is not None else ""))

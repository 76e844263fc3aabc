"""``iglnav localize MAPDIR --goal-rgb IMG [--goal-depth IMG] [--goal-camera CAM | --goal-hfov DEG] [--init POSE]
--out pose.json``: the 6-DoF pose of a goal photo in a saved map (coarse search, then fine; or fine from --init)."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app


def read_goal(goal_rgb: str, goal_depth: Optional[str], goal_camera: Optional[str], goal_hfov: Optional[float]):
    """The CLI's goal inputs -> :class:`GoalImage` (every check before any work: bad input is one error)."""
    import math
    from pathlib import Path

    import numpy as np

    from iglnav_geo.data.images import read_color, read_depth
    from iglnav_geo.errors import CameraError, ConfigError, DataError
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.localize.types import GoalImage

    if goal_camera is not None and goal_hfov is not None:
        raise ConfigError("both --goal-camera and --goal-hfov given", "command line", "at most one of them")
    if goal_hfov is not None and not 0.0 < goal_hfov < 180.0:
        raise ConfigError(f"goal hfov {goal_hfov}", "--goal-hfov", "degrees in (0, 180)")
    rgb = read_color(goal_rgb)
    h, w = rgb.shape[:2]
    depth = None
    if goal_depth is not None:
        if goal_depth.endswith(".npy"):
            try:
                depth = np.load(goal_depth, allow_pickle=False)
            except (ValueError, OSError) as e:
                raise DataError(f"depth file cannot be read ({e})", goal_depth, "a float32 .npy in metres") from None
            if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
                raise DataError(f"depth array has shape {depth.shape} and dtype {depth.dtype}", goal_depth,
                                "a 2-D float .npy in metres")
            depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
        else:
            depth = read_depth(goal_depth, 1000.0)
        if depth.shape != (h, w):
            raise DataError(f"goal depth is {depth.shape[1]}x{depth.shape[0]} but the photo is {w}x{h}", goal_depth,
                            "a depth image of the photo's size")
        if not (depth > 0).any():
            raise DataError("goal depth has no valid pixel", goal_depth, "depth in millimetres, 0 = invalid")
    cam = None
    if goal_camera is not None:
        cam = Camera.from_json(goal_camera)
        if (cam.width, cam.height) != (w, h):
            raise CameraError(f"camera is {cam.width}x{cam.height} but the photo is {w}x{h}", goal_camera,
                              "the photo's size")
    return GoalImage(rgb, depth, cam, None if goal_hfov is None else math.radians(goal_hfov), Path(goal_rgb).name)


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
    from pathlib import Path

    from iglnav_geo.cli.common import check_rerun_path, echo, given, load_config, print_json, progress, set_quiet
    from iglnav_geo.config import config_from_dict
    from iglnav_geo.data import load_pose_file
    from iglnav_geo.data.images import write_color
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.io_utils import atomic_write_json
    from iglnav_geo.localize.fine import FineConfig
    from iglnav_geo.pipelines.localize_goal import LocalizeConfig, map_paths, run

    set_quiet(quiet)
    check_rerun_path(rerun)
    file_cfg = load_config(config_file, LocalizeConfig)
    out_p = Path(out)
    if out_p.suffix.lower() != ".json":
        raise ConfigError(f"output '{out}'", "--out", "a .json file name")
    if candidates < 1:
        raise ConfigError(f"--candidates {candidates}", "--candidates", ">= 1")
    paths = map_paths(map_dir)
    goal = read_goal(goal_rgb, goal_depth, goal_camera, goal_hfov)
    T0 = load_pose_file(init) if init is not None else None
    if T0 is None and not paths["embedding"].is_file():
        raise ConfigError("no --init and the map has no embedding.npz for the coarse search",
                          str(paths["embedding"]), "--init POSE or a map folder written by `iglnav map`")
    fine = {"matcher": matcher, "polish": polish}
    cfg = LocalizeConfig(max_candidates=candidates)
    if file_cfg is not None:
        from iglnav_geo.errors import ConfigError as _CE
        from iglnav_geo.localize.coarse import CoarseConfig

        try:  # the nested dicts are typed configs too: unknown keys and bad values are named with the file
            config_from_dict(FineConfig, file_cfg.fine, "fine").validate()
            config_from_dict(CoarseConfig, file_cfg.coarse, "coarse").validate()
        except _CE as e:
            raise _CE(e.what, f"{config_file}, key '{e.where}'", e.expected) from None
        fine = {**file_cfg.fine, **{k: v for k, v in fine.items() if given(ctx, k)}}
        cfg = LocalizeConfig(fine=file_cfg.fine, coarse=file_cfg.coarse, coarse_weights=file_cfg.coarse_weights,
                             max_candidates=candidates if given(ctx, "candidates") else file_cfg.max_candidates)
    cfg.fine = FineConfig(**{**FineConfig().to_dict(), **fine}).validate().to_dict()
    rr_log = None
    if rerun is not None:
        from iglnav_geo.rerun_log import RerunLog

        rr_log = RerunLog(rerun)
    try:
        res, pic = run(map_dir, goal, T0, cfg, progress, rerun_log=rr_log)
    finally:
        if rr_log is not None:
            rr_log.close()
    pic_p = out_p.with_suffix(".png")
    res["picture"] = str(pic_p) if pic is not None else None
    if pic is not None:
        write_color(pic_p, pic)
    atomic_write_json(out_p, res)
    if json_out:
        print_json({k: v for k, v in res.items() if k not in ("iterations", "config")})
        return
    last = res["iterations"][-1] if res["iterations"] else {}
    n_inl = last.get("ransac_inliers", last.get("pnp_inliers", 0))
    if res["status"] == "localized":
        t = res["T_world_cam"]
        echo(f"localized: camera at ({t[0][3]:.3f}, {t[1][3]:.3f}, {t[2][3]:.3f}) m, confidence "
             f"{res['confidence']:.2f}, {n_inl} inlier matches, {len(res['iterations'])} iterations, "
             f"{res['timings']['total_s']:.1f} s")
    else:
        echo(f"not localized: {res['reason']} ({res['timings']['total_s']:.1f} s)")
    echo(f"wrote {out_p}" + (f" and {pic_p}" if pic is not None else ""))

"""``iglnav calibrate stopper``: choose the stopper's inlier threshold tau on episodes a user made."""
from __future__ import annotations

from typing import List, Optional

import typer

from iglnav_geo.cli.app import app

calibrate_app = typer.Typer(
    help="Calibrate a stage on simulator episodes.\n\n"
         "Example: iglnav calibrate stopper e-narrow.json.gz e-wide.json.gz --out stopper.json",
    no_args_is_help=True)
app.add_typer(calibrate_app, name="calibrate")


@calibrate_app.command("stopper")
def stopper(
    episodes: Optional[List[str]] = typer.Argument(None, help="episode files written by 'iglnav episodes' "
                                                   "(.json / .json.gz; several are pooled)"),
    out: str = typer.Option(..., "--out", "-o", help="result file to write (.json): the chosen tau, its "
                            "precision / recall, the sweep over tau and every sample"),
    rows: Optional[str] = typer.Option(None, "--rows", help="instead of EPISODES: the samples of an earlier "
                                       "result file (choose again, e.g. with another --min-precision, no maps built)"),
    min_precision: float = typer.Option(0.9, "--min-precision", help="choose the tau of highest recall whose "
                                        "precision reaches this (none does: the tau of best F1)"),
    per_path: int = typer.Option(6, "--per-path", help="agent positions along each episode's path to the goal"),
    yaws: int = typer.Option(4, "--yaws", help="headings asked at each of those positions"),
    far: int = typer.Option(4, "--far", help="poses per episode elsewhere on the navigable floor"),
    seed: int = typer.Option(0, "--seed", help="random seed of the headings and the far poses"),
    map_stride: Optional[int] = typer.Option(None, "--map-stride", help="pixel stride of the map the stopper "
                                             "renders (the igl agent maps at 2; default: the map's default)"),
    explore_step: float = typer.Option(1.0, "--explore-step", help="metres between the map's look-arounds "
                                       "along each episode's path"),
    explore_yaws: int = typer.Option(6, "--explore-yaws", help="views in each look-around of the map"),
    stopper_config: Optional[str] = typer.Option(None, "--stopper-config", help="YAML or JSON file of "
                                                 "StopperConfig fields (matcher, match_width, min_pose_inliers, ...)"),
    json_out: bool = typer.Option(False, "--json", help="print the result (without the samples) as JSON"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Choose the stopper's tau on simulator episodes; write its precision / recall.

    The stopper fires when more than tau goal-photo matches are verified
    against a render of the map. Per episode file, a map of the scene is built
    along the episodes' paths, each goal photo is rendered, and the stopper is
    asked at poses near the goal and elsewhere; tau is read off precision and
    recall against the truth (goal within 2 m, >= 30% of its view in sight).

    Example: iglnav calibrate stopper e7.json.gz --map-stride 2 --out s.json

    e7.json.gz: iglnav episodes builtin:apartment-7 -p freeview-narrow --n 8
    --seed 7 --out e7.json.gz. Then 'stopper_tau: TAU' in an agent config
    file (iglnav navigate --config FILE).
    """
    from iglnav_geo.cli.common import check_out_file, echo, load_config, print_json, progress, set_quiet
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.io_utils import atomic_write_json

    set_quiet(quiet)
    check_out_file(out, "--out", (".json",))
    if bool(episodes) == bool(rows):
        raise ConfigError("give EPISODES or --rows" + (", not both" if rows else ""), "EPISODES / --rows",
                          "episode files written by iglnav episodes, or an earlier result file")
    if not 0.0 < min_precision <= 1.0:
        raise ConfigError(f"--min-precision is {min_precision:g}", "--min-precision", "a fraction in (0, 1]")
    stopper_options = {}
    if stopper_config:
        from iglnav_geo.config import config_to_dict
        from iglnav_geo.localize.stopper import StopperConfig

        stopper_options = config_to_dict(load_config(stopper_config, StopperConfig))
    from iglnav_geo.pipelines import calibrate_stopper as cs

    if rows:
        res = cs.recalibrate(rows, min_precision, stopper_options or None)
    else:
        if map_stride is not None and map_stride < 1:
            raise ConfigError(f"--map-stride is {map_stride}", "--map-stride", "an integer >= 1")
        res = cs.calibrate_files(episodes, per_path=per_path, yaws=yaws, far=far, seed=seed,
                                 map_options={"stride": map_stride} if map_stride else None,
                                 stopper_options=stopper_options or None, min_precision=min_precision,
                                 explore_step_m=explore_step, explore_yaws=explore_yaws, progress=progress)
    atomic_write_json(out, res)
    if json_out:
        print_json({k: v for k, v in res.items() if k != "rows"})
        return
    c, p = res["chosen"], res["with_pose_check"]
    echo(f"Chosen tau {res['tau']}: precision {c['precision']:.2f}, recall {c['recall']:.2f} ({c['fires']} firings "
         f"over {c['samples']} stopper checks, {c['in_view']} with the goal in view; min precision "
         f"{res['min_precision']:g}).")
    echo(f"  with the pose check (>= {p['min_pose_inliers']} pose inliers, goal within {p['max_distance_m']:g} m): "
         f"precision {p['precision']:.2f}, recall {p['recall']:.2f}.")
    echo(f"Wrote {out}. Use it: 'stopper_tau: {res['tau']}' in an agent config file (iglnav navigate --config), "
         f"or 'tau: {res['tau']}' in a StopperConfig file.")

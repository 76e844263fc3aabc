"""``iglnav episodes``: generate image-goal episodes in a scene for a protocol."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app


UP_AXES = ("auto", "z", "y", "x", "-z", "-y", "-x")


@app.command()
def episodes(
    scene: str = typer.Argument(..., help="mesh file (.ply/.obj/.glb) or builtin:apartment-SEED"),
    protocol: str = typer.Option("nrns", "--protocol", "-p", help="nrns | freeview-narrow | freeview-wide | habitat"),
    n: int = typer.Option(30, "--n", help="number of episodes (spread evenly over easy / medium / hard)"),
    seed: int = typer.Option(0, "--seed", help="random seed (same seed, same episodes)"),
    out: str = typer.Option(..., "--out", "-o", help="episode file to write (.json or .json.gz)"),
    up_axis: Optional[str] = typer.Option(None, "--up-axis",
                                          help="mesh up axis: z, y, x, -z, -y, -x or auto (default: auto)"),
    success_distance: Optional[float] = typer.Option(None, "--success-distance",
                                                     help="success radius in metres stored with the protocol"),
    json_out: bool = typer.Option(False, "--json", help="print the summary as one JSON object"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
    config_file: Optional[str] = typer.Option(None, "--config", help="protocol config file, YAML or JSON: fields "
                                              "of the --protocol to change (goal_hfov_deg, max_steps, ...; see "
                                              "iglnav_geo/sim/protocols.py), saved with the episodes"),
) -> None:
    """Generate image-goal episodes (start, goal photo camera, difficulty, path type) in SCENE.

    Example: iglnav episodes builtin:apartment-7 --protocol freeview-narrow --n 30 --seed 1 --out e.json.gz
    """
    from iglnav_geo.cli.common import check_out_file, echo, print_json, progress, set_quiet

    set_quiet(quiet)
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.pipelines.episodes import generate

    if n <= 0:
        raise ConfigError(f"--n is {n}", "--n", "a positive number of episodes")
    check_out_file(out, "--out", (".json", ".json.gz"))
    if up_axis is not None:
        if up_axis not in UP_AXES:
            raise ConfigError(f"unknown up axis '{up_axis}'", "--up-axis", ", ".join(UP_AXES))
        if scene.startswith("builtin:") and up_axis not in ("auto", "z"):
            raise ConfigError(f"--up-axis {up_axis} does nothing for a builtin scene (they are z-up)", "--up-axis",
                              "a mesh file SCENE (.ply/.obj/.glb), or no --up-axis")
    from iglnav_geo.cli.common import load_config
    from iglnav_geo.sim.protocols import Protocol, get_protocol

    proto = protocol
    if config_file:
        proto = load_config(config_file, Protocol, base=get_protocol(protocol))
    bar = progress(None, total=n, desc="episodes")
    try:
        res = generate(scene, proto, n, seed, out, up_axis=up_axis, success_distance=success_distance,
                       progress=bar.update)
    finally:
        bar.close()
    if json_out:
        print_json(res)
        return
    d, t = res["by_difficulty"], res["by_path_type"]
    echo(f"Wrote {res['episodes']} of {res['requested']} episodes to {res['out']} (protocol {res['protocol']}, "
         f"scene {res['scene']}, up axis {res['up_axis']}).")
    echo(f"  difficulty  easy {d['easy']:>4}   medium {d['medium']:>4}   hard {d['hard']:>4}")
    echo(f"  path type   straight {t['straight']:>4}   curved {t['curved']:>4}")
    echo(f"  geodesic distances run {res['geodesic_distance_m']['min']:.2f} to "
         f"{res['geodesic_distance_m']['max']:.2f} m over {res['navigable_area_m2']:.1f} m2 of navigable floor.")
    if res["shortfall"]:
        short = " and ".join(f"{k} {v}" for k, v in res["shortfall"].items())
        echo(f"Note: the scene holds too few start-goal pairs for {short} episode(s); those difficulties are left "
             "short, not filled with episodes of another difficulty.")

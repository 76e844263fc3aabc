"""``iglnav episodes``: generate image-goal episodes in a scene for a protocol."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app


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
) -> None:
    """Generate image-goal episodes (start, goal photo camera, difficulty, path type) in SCENE.

    Example: iglnav episodes builtin:apartment-7 --protocol freeview-narrow --n 30 --seed 1 --out e.json.gz
    """
    from iglnav_geo.cli.common import echo, print_json, progress
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.pipelines.episodes import generate

    if n <= 0:
        raise ConfigError(f"--n is {n}", "--n", "a positive number of episodes")
    if not (out.endswith(".json") or out.endswith(".json.gz")):
        raise ConfigError(f"output '{out}'", "--out", "a .json or .json.gz file name")
    bar = progress(None, total=n, desc="episodes")
    try:
        res = generate(scene, protocol, n, seed, out, up_axis=up_axis, success_distance=success_distance,
                       progress=bar.update)
    finally:
        bar.close()
    if json_out:
        print_json(res)
        return
    d = res["by_difficulty"]
    echo(f"wrote {res['episodes']} of {res['requested']} episodes to {res['out']} ({res['protocol']}, "
         f"scene {res['scene']}, up axis {res['up_axis']})")
    echo(f"  difficulty: easy {d['easy']}, medium {d['medium']}, hard {d['hard']}; path type: straight "
         f"{res['by_path_type']['straight']}, curved {res['by_path_type']['curved']}")
    echo(f"  geodesic distance {res['geodesic_distance_m']['min']:.2f}-{res['geodesic_distance_m']['max']:.2f} m, "
         f"navigable area {res['navigable_area_m2']:.1f} m2")
    if res["shortfall"]:
        echo(f"  note: the scene holds too few start-goal pairs for {res['shortfall']} (bins are not bent)")

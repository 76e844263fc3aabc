"""``iglnav demo``: the embedded default, one free-view episode in a built-in apartment."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app


@app.command()
def demo(
    out: str = typer.Option("runs/demo", "--out", "-o", help="output folder"),
    scene: str = typer.Option("builtin:apartment-0", "--scene", help="scene spec (mesh or builtin:apartment-SEED)"),
    protocol: str = typer.Option("freeview-narrow", "--protocol", "-p", help="nrns | freeview-narrow | "
                                 "freeview-wide | habitat"),
    seed: int = typer.Option(0, "--seed", help="episode seed"),
    rerun: Optional[str] = typer.Option(None, "--rerun", help="also log frames, map, path and goal camera to "
                                        "FILE.rrd for the rerun viewer (pip install -e '.[viz]')"),
    json_out: bool = typer.Option(False, "--json", help="print the results as one JSON object"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Build a procedural apartment, make one free-view image-goal episode, navigate it, write a report.

    The agent is the privileged ORACLE (geodesic follower) until the igl agent reaches goals (see the README).
    It then maps what the agent saw into a Gaussian map and renders the goal camera's view from it.
    Writes OUT/report.html (open it in a browser), episodes.json.gz, results.json, goal.png, goal_from_map.png,
    topdown.png, config.json, map/.

    Example: iglnav demo --out runs/demo
    """
    from iglnav_geo.cli.common import check_out_dir, check_rerun_path, echo, print_json, progress, set_quiet

    set_quiet(quiet)
    check_rerun_path(rerun)
    from iglnav_geo.pipelines.demo import run

    check_out_dir(out, "--out")
    bar = progress(None, total=4, desc="demo")
    try:
        res = run(out=out, scene=scene, protocol=protocol, seed=seed, progress=lambda *_: bar.update(1),
                  rerun=rerun)
    finally:
        bar.close()
    if json_out:
        print_json(res)
        return
    s = res["results"]["summary"]
    e = res["results"]["episodes"][0]
    m = res["results"]["mapping"]
    echo(f"Demo in {scene}, protocol {s['protocol']}: agent {s['agent']} (the privileged oracle, until the igl "
         f"agent reaches goals) drove a {e['difficulty']} {e['path_type']} episode, geodesic {e['geodesic_distance']:.2f} m, in "
         f"{e['steps']} steps over {e['path_length']:.2f} m; it {'succeeded' if e['success'] else 'failed'} "
         f"(SPL {e['spl']:.3f}) and ended {e['distance_to_goal']:.2f} m from the goal.")
    psnr = "n/a" if m["goal_view_psnr_db"] is None else f"{m['goal_view_psnr_db']:.1f} dB"
    err_m = m["goal_view_median_depth_error_m"]
    derr = "n/a" if err_m is None else f"{100 * err_m:.1f} cm"
    if m.get("goal_view_median_depth_error_centre_depth_m") is not None:
        derr += f" ({100 * m['goal_view_median_depth_error_centre_depth_m']:.1f} cm with the centre depth)"
    echo(f"It mapped {m['frames_integrated']} views into {m['gaussians']} Gaussians. Rendered from the map, the goal "
         f"view is {100 * m['goal_view_coverage']:.0f}% covered, PSNR {psnr}, median depth error {derr}.")
    echo(f"Wrote {res['out']}/: {', '.join(res['files'])} in {res['timings']['total_s']:.1f} s.")
    echo(f"Report: {res['out']}/report.html (open it in a browser)" + (f"; rerun log: {rerun}" if rerun else ""))

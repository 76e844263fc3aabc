"""``iglnav demo``: the embedded default, one free-view episode in a built-in apartment."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app


@app.command()
def demo(
    out: str = typer.Option("runs/demo", "--out", "-o", help="output folder: report.html and the files listed "
                                                             "below"),
    scene: str = typer.Option("builtin:apartment-11", "--scene", help="scene spec (mesh or builtin:apartment-SEED)"),
    agent: str = typer.Option("igl", "--agent", "-a", help="igl (default) | frontier | match-only | oracle | "
                              "explore | random"),
    difficulty: str = typer.Option("easy", "--difficulty", help="which of the three episodes generated (one per "
                                   "difficulty) to run: easy | medium | hard | longest"),
    protocol: str = typer.Option("freeview-narrow", "--protocol", "-p", help="nrns | freeview-narrow | "
                                 "freeview-wide | habitat"),
    seed: int = typer.Option(1000, "--seed", help="episode seed (the demo runs the first episode of "
                                                 "--difficulty among 12 made with it; 1000 is the benchmark's first "
                                                 "file)"),
    rerun: Optional[str] = typer.Option(None, "--rerun", help="also log frames, map, path and goal camera to "
                                        "FILE.rrd for the rerun viewer (pip install -e '.[viz]')"),
    json_out: bool = typer.Option(False, "--json", help="print the results as one JSON object"),
    config_file: Optional[str] = typer.Option(None, "--config", help="agent config file, YAML or JSON (igl: "
                                              "IglConfig fields such as stopper_tau, sigma_a, navigator: {...}; "
                                              "others: their options); saved in config.json"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Build a procedural apartment, make a free-view image-goal episode, let the igl agent navigate it, write a
    report.

    The igl agent gets only the goal photo and its own posed RGB-D frames: it maps, runs the coarse search, the
    stopper and the fine stage, and drives to the goal it found. The demo then renders the goal camera from the
    agent's map at the estimated pose, and maps what the agent saw to render the true goal view.
    Writes OUT/report.html (open it in a browser), episodes.json.gz, results.json, goal.png, goal_from_map.png,
    goal_at_estimate.png, topdown.png, config.json, map/.

    Example: iglnav demo --out runs/demo (or: iglnav demo --scene builtin:apartment-3 --seed 2 --agent match-only)
    """
    from iglnav_geo.cli.common import check_out_dir, check_rerun_path, echo, print_json, progress, set_quiet

    set_quiet(quiet)
    check_rerun_path(rerun)
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.navigate.agents import agent_names
    from iglnav_geo.pipelines.demo import DIFFICULTIES, run

    if agent not in agent_names():
        raise ConfigError(f"unknown agent '{agent}'", "--agent", ", ".join(agent_names()))
    if difficulty not in DIFFICULTIES:
        raise ConfigError(f"unknown difficulty '{difficulty}'", "--difficulty", ", ".join(DIFFICULTIES))
    options = None
    if config_file:
        from iglnav_geo.config import read_config_mapping
        from iglnav_geo.navigate.agents import check_agent_options

        options = check_agent_options(agent, read_config_mapping(config_file), where=config_file)
    check_out_dir(out, "--out")
    bar = progress(None, total=4, desc="demo")
    try:
        res = run(out=out, scene=scene, protocol=protocol, seed=seed, progress=lambda *_: bar.update(1),
                  rerun=rerun, agent=agent, difficulty=difficulty, agent_options=options)
    finally:
        bar.close()
    if json_out:
        print_json(res)
        return
    from iglnav_geo.pipelines.demo import summary_lines

    for line in summary_lines(res["results"]):  # the same sentences report.html opens with
        echo(line)
    echo(f"Wrote {res['out']}/: {', '.join(res['files'])} in {res['timings']['total_s']:.1f} s.")
    echo(f"Report: {res['out']}/report.html (open it in a browser)" + (f"; rerun log: {rerun}" if rerun else ""))

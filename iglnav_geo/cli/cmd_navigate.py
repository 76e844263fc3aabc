"""``iglnav navigate``: run an agent through an episode file and measure it."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app


@app.command()
def navigate(
    episodes: str = typer.Argument(..., help="episode file (.json / .json.gz) from `iglnav episodes`"),
    agent: str = typer.Option(..., "--agent", "-a", help="agent name: oracle | random (later: igl, frontier, ...)"),
    out: str = typer.Option(..., "--out", "-o", help="output folder for results.json and config.json"),
    seed: int = typer.Option(0, "--seed", help="seed of the agent and of actuation noise"),
    success_distance: Optional[float] = typer.Option(None, "--success-distance",
                                                     help="override the protocol's success radius (metres)"),
    noise: bool = typer.Option(False, "--noise", help="Habitat-style actuation noise on every action"),
    limit: Optional[int] = typer.Option(None, "--limit", help="run only the first N episodes"),
    json_out: bool = typer.Option(False, "--json", help="print the summary as one JSON object"),
) -> None:
    """Run an agent through image-goal episodes; write DIR/results.json (summary + per-episode metrics).

    Example: iglnav navigate e.json.gz --agent oracle --out runs/oracle
    """
    from iglnav_geo.cli.common import check_out_dir, echo, print_json, progress, require_file
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.navigate.agents import agent_names
    from iglnav_geo.pipelines.episodes import navigate as run_nav

    if agent not in agent_names():
        raise ConfigError(f"unknown agent '{agent}'", "--agent", f"one of {', '.join(agent_names())}")
    if limit is not None and limit <= 0:
        raise ConfigError(f"--limit is {limit}", "--limit", "a positive number")
    require_file(episodes, "episode file", "a .json or .json.gz episode file")
    check_out_dir(out, "--out")
    from iglnav_geo.sim.episodes import load_episodes

    total = len(load_episodes(episodes).episodes)
    bar = progress(None, total=min(total, limit or total), desc=f"navigate ({agent})")
    try:
        res = run_nav(episodes, agent, out, seed=seed, success_distance=success_distance, noise=noise, limit=limit,
                      progress=bar.update)
    finally:
        bar.close()
    s = res["summary"]
    if json_out:
        print_json(s)
        return

    def f(v):
        return "-" if v is None else f"{v:.3f}"

    echo(f"Ran {s['episodes']} episodes with agent {agent}, protocol {s['protocol']} (success within "
         f"{s['success_distance_m']} m {s['success_metric']}, STOP {'required' if s['stop_required'] else 'not needed'}"
         f"), {'with Habitat-style actuation noise on every action' if noise else 'without actuation noise'}.")
    echo(f"  {'difficulty':<10} {'episodes':>8} {'SR':>6} {'SPL':>6}")
    for name, b in s["by_difficulty"].items():
        echo(f"  {name:<10} {b['episodes']:>8} {f(b['success_rate']):>6} {f(b['spl']):>6}")
    echo(f"  {'all':<10} {s['episodes']:>8} {f(s['success_rate']):>6} {f(s['spl']):>6}   final distance "
         f"{f(s['distance_to_goal'])} m")
    echo(f"Wrote {out}/results.json and config.json.")

"""``iglnav navigate``: run an agent through an episode file, in parallel, and measure it."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app


@app.command()
def navigate(
    episodes: str = typer.Argument(..., help="episode file (.json / .json.gz) from `iglnav episodes`"),
    agent: str = typer.Option(..., "--agent", "-a", help="agent name: igl | frontier | match-only | oracle | random"),
    out: str = typer.Option(..., "--out", "-o", help="output folder: results.json, summary.json, summary.md, "
                                             "config.json, run.json, episodes/ID.json and ID.png"),
    workers: int = typer.Option(1, "--workers", "-j", help="parallel worker processes (or Ray CPUs)"),
    threads: int = typer.Option(1, "--threads", help="numba / torch / OpenCV threads per worker, with --workers 1 "
                                "too (results do not depend on it at 1; 0: all cores, for a run alone on the "
                                "machine)"),
    ray_address: Optional[str] = typer.Option(None, "--ray-address",
                                              help="run on Ray: HOST:PORT of a running head, or 'local'"),
    resume: bool = typer.Option(False, "--resume", help="continue a killed run in OUT: skip finished episodes"),
    seed: int = typer.Option(0, "--seed", help="seed of the agents and of actuation noise (per episode)"),
    success_distance: Optional[float] = typer.Option(None, "--success-distance",
                                                     help="override the protocol's success radius (metres)"),
    noise: bool = typer.Option(False, "--noise", help="Habitat-style actuation noise on every action"),
    limit: Optional[int] = typer.Option(None, "--limit", help="run only the first N episodes"),
    no_plots: bool = typer.Option(False, "--no-plots", help="skip the per-episode trajectory PNGs"),
    json_out: bool = typer.Option(False, "--json", help="print the summary as one JSON object"),
    agent_pose: Optional[str] = typer.Option(None, "--agent-pose", help="gt | noisy | none: what pose the agent's "
                                             "frames carry (default: the protocol's, gt)"),
    goal_depth: bool = typer.Option(False, "--goal-depth", help="the goal photos come with depth (RGB-D goal "
                                    "camera): every agent gets the rendered goal depth (default: the protocol's, "
                                    "none)"),
    config_file: Optional[str] = typer.Option(None, "--config", help="agent config file, YAML or JSON: igl / "
                                              "frontier / explore take IglConfig fields (navigator: {...}, "
                                              "stopper_tau, sigma_a, ...), match-only its options"),
    rerun: Optional[str] = typer.Option(None, "--rerun", help="also log the first episode (agent frames, the "
                                        "agent's map, path, goal camera, coarse activation) to FILE.rrd "
                                        "(pip install -e '.[viz]')"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Run an agent through image-goal episodes (in parallel) and measure it.

    Writes DIR/results.json (summary + per-episode metrics),
    DIR/summary.json and DIR/summary.md (tables by protocol, difficulty, path type, FOV split, scene source),
    DIR/episodes/ID.json + ID.png (one per episode, written as each ends), DIR/config.json (what --resume checks)
    and DIR/run.json (running, complete, failed or interrupted). Same seed, same results, whatever --workers or
    --ray-address. Ctrl-C keeps the finished episodes: --resume continues.

    Example: iglnav navigate e.json.gz --agent igl --out runs/igl --workers 2
    """
    from iglnav_geo.cli.common import print_json, progress, set_quiet
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.pipelines.navigate_eval import evaluate

    set_quiet(quiet)
    if threads < 0:
        raise ConfigError(f"--threads is {threads}", "--threads", "a number of threads >= 1, or 0 for all cores")
    options, total = _check_navigate(episodes, agent, out, workers, limit, agent_pose, config_file, rerun)
    bar = progress(None, total=min(total, limit or total), desc=f"navigate ({agent})")
    try:
        res = evaluate(episodes, agent, out, workers=workers, ray_address=ray_address, resume=resume, seed=seed,
                       success_distance=success_distance, noise=noise, limit=limit, plots=not no_plots,
                       progress=bar.update, agent_options=options, agent_pose=agent_pose, rerun=rerun,
                       goal_depth=True if goal_depth else None, threads=threads)
    finally:
        bar.close()
    if json_out:
        print_json(res["summary"])
        return
    _print_navigate(res, agent, noise, out)


def _check_navigate(episodes, agent, out, workers, limit, agent_pose, config_file, rerun) -> tuple:
    """Every check of navigate's options before any work: (agent options from --config, episodes in the file)."""
    from iglnav_geo.cli.common import check_out_dir, check_rerun_path, require_file
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.navigate.agents import agent_names, check_agent_options

    check_rerun_path(rerun)
    if agent_pose is not None and agent_pose not in ("gt", "noisy", "none"):
        raise ConfigError(f"agent pose '{agent_pose}'", "--agent-pose", "gt, noisy or none")
    if agent not in agent_names():
        raise ConfigError(f"unknown agent '{agent}'", "--agent", f"one of {', '.join(agent_names())}")
    if workers < 1:
        raise ConfigError(f"--workers is {workers}", "--workers", "a number of worker processes >= 1")
    if limit is not None and limit <= 0:
        raise ConfigError(f"--limit is {limit}", "--limit", "a positive number")
    require_file(episodes, "episode file", "a .json or .json.gz episode file")
    check_out_dir(out, "--out")
    options = None
    if config_file:
        from iglnav_geo.config import read_config_mapping

        options = check_agent_options(agent, read_config_mapping(config_file), where=config_file)
    from iglnav_geo.sim.episodes import load_episodes

    return options, len(load_episodes(episodes).episodes)


def _print_navigate(res: dict, agent: str, noise: bool, out: str) -> None:
    from iglnav_geo.cli.common import echo

    s = res["summary"]
    pose = (res.get("config") or {}).get("agent_pose")

    def f(v):
        return "-" if v is None else f"{v:.3f}"

    pose_words = {"none": "agent_pose none (frames reach the agent without a pose: it tracks itself by odometry)",
                  "noisy": "agent_pose noisy (the agent's frames carry a noisy pose)"}.get(pose, f"agent_pose {pose}")
    echo(f"Ran {s['episodes']} episodes with agent {agent} ({s['errors']} errors, {s['resumed']} resumed), protocol "
         f"{s['protocol']} (success within {s['success_distance_m']} m {s['success_metric']}, STOP "
         f"{'required' if s['stop_required'] else 'not needed'}), "
         f"{'with Habitat-style actuation noise on every action' if noise else 'without actuation noise'}, "
         f"{pose_words}, {s['engine']} x {s['workers']} workers.")
    echo(f"  {'difficulty':<10} {'episodes':>8} {'SR':>6} {'SPL':>6}")
    for name, b in s["by_difficulty"].items():
        echo(f"  {name:<10} {b['episodes']:>8} {f(b['success_rate']):>6} {f(b['spl']):>6}")
    echo(f"  {'all':<10} {s['episodes']:>8} {f(s['success_rate']):>6} {f(s['spl']):>6}   final distance "
         f"{f(s['distance_to_goal'])} m")
    echo(f"Wrote {out}/results.json, summary.json and summary.md.")


@app.command()
def benchmark(
    out: str = typer.Option(..., "--out", "-o", help="output folder (episodes/, runs/, benchmark.json, .md); with "
                            "--report the markdown file to write"),
    report: Optional[list[str]] = typer.Option(None, "--report", help="do not run: read result files (a navigate "
                                               "or benchmark folder, results.json, summary.json, or a per-episode "
                                               "CSV; AGENT=PATH names the agent) and write the tables to --out; "
                                               "repeat for several"),
    csv_out: Optional[str] = typer.Option(None, "--csv", help="with --report: also write every episode as one CSV "
                                          "line (and its provenance beside it)"),
    agents: str = typer.Option("igl,frontier,match-only,oracle", "--agents", help="comma-separated agent names"),
    n_per: int = typer.Option(13, "--n", help="free-view episodes per scene and FOV split"),
    habitat_n: int = typer.Option(6, "--habitat-n", help="Habitat ImageNav episodes per scene (0: none)"),
    replica: Optional[str] = typer.Option(None, "--replica", help="Replica mesh to add (office0_mesh.ply)"),
    workers: int = typer.Option(1, "--workers", "-j", help="parallel worker processes (or Ray CPUs)"),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", help="HOST:PORT of a Ray head, or 'local'"),
    resume: bool = typer.Option(False, "--resume", help="continue a killed benchmark in OUT"),
    limit: Optional[int] = typer.Option(None, "--limit", help="only the first N episodes of every file"),
    agent_pose: str = typer.Option("gt", "--agent-pose", help="gt (as in the paper) | none (igl and frontier "
                                                              "track themselves with odometry)"),
    pose_none: str = typer.Option("", "--pose-none", help="comma-separated agents also run under agent_pose "
                                                          "none (rows AGENT@pose-none), e.g. igl"),
    goal_depth_agents: str = typer.Option("", "--goal-depth-agents", help="comma-separated agents also run with "
                                          "the goal photo's depth (rows AGENT@goal-depth), e.g. igl"),
    scenes: str = typer.Option("", "--scenes", help="comma-separated scenes of the free-view files (e.g. "
                               "builtin:apartment-41,builtin:apartment-42; default: builtin:apartment-11,-12,-13)"),
    episode_seed: int = typer.Option(1000, "--episode-seed", help="seed of the first scene's narrow episode file; "
                                     "the others follow as episode_seed + 10 x scene + protocol (fresh episodes "
                                     "on scenes used before)"),
    dry_run: bool = typer.Option(False, "--dry-run", help="only write the episode files and the plan "
                                                          "(benchmark_plan.json: files, seeds, counts)"),
    json_out: bool = typer.Option(False, "--json", help="print the tables as one JSON object"),
) -> None:
    """Run every agent on the regenerable free-view benchmark (3 procedural apartments, plus Replica office0
    with --replica; narrow and wide FOV; all difficulties) and the Habitat ImageNav protocol; write
    DIR/benchmark.json and DIR/benchmark.md (the paper's Easy / Medium / Hard / Overall x SR / SPL layout) and
    DIR/episodes.csv (every episode of every row).

    Example: iglnav benchmark --out runs/bench --replica ../shared/data/replica-office0/office0_mesh.ply -j 2

    Example (tables from result files): iglnav benchmark --report runs/bench --report igl=docs/results/igl_freeview.csv
    --out docs/benchmarks.md --csv docs/results/igl_freeview.csv
    """
    from iglnav_geo.cli.common import echo, print_json
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.pipelines.benchmark import run

    if report:
        from iglnav_geo.pipelines.benchmark_report import run as run_report

        cmd = "iglnav benchmark " + " ".join(f"--report {r}" for r in report) + f" --out {out}" + \
            (f" --csv {csv_out}" if csv_out else "")
        rep = run_report(list(report), out, csv_out, command=cmd)
        if json_out:
            print_json({k: v for k, v in rep.items() if k != "rows"})
            return
        for a, c in rep["pooled"].items():
            echo(f"  {a:<16} {c['episodes']:>4} free-view episodes  SR {100 * c['sr']:5.1f} %  SPL {c['spl']:.3f}")
        echo(f"Read {len(rep['sources'])} source(s), {len(rep['rows'])} episodes; wrote {out}"
             + (f" and {csv_out}" if csv_out else "") + ".")
        return
    if csv_out:
        raise ConfigError("--csv without --report", "--csv", "--report SOURCE (the rows to write)")

    names = [a.strip() for a in agents.split(",") if a.strip()]
    if not names:
        raise ConfigError("no agents given", "--agents", "comma-separated names such as igl,frontier")
    if workers < 1 or n_per < 1 or habitat_n < 0:
        raise ConfigError("--workers and --n must be >= 1, --habitat-n >= 0", "--workers/--n/--habitat-n",
                          "positive counts")
    extra = _names(pose_none)
    more = {"goal_depth_agents": _names(goal_depth_agents), "episode_seed": episode_seed}
    if _names(scenes):
        more["scenes"] = _names(scenes)
    res = run(out, agents=names, n_per=n_per, habitat_n=habitat_n, replica=replica, workers=workers,
              ray_address=ray_address, resume=resume, limit=limit, agent_pose=agent_pose, pose_none=extra,
              dry_run=dry_run, **more)
    if dry_run:
        m = res["meta"]
        if json_out:
            print_json(res)
            return
        for f in m["files"]:
            echo(f"  {f['file']:<36} seed {f['seed']:>5}  {f['episodes']:>3} episodes  {f['by_difficulty']}")
        echo(f"{m['episodes_planned']['freeview']} free-view and {m['episodes_planned']['habitat']} Habitat "
             f"episodes per agent; {res['jobs']} jobs. Wrote {out}/benchmark_plan.json.")
        return
    if json_out:
        print_json(res)
        return
    from pathlib import Path

    echo((Path(out) / "benchmark.md").read_text())


def _names(text: str) -> tuple:
    """The names of a comma-separated option, blanks dropped."""
    return tuple(a.strip() for a in text.split(",") if a.strip())

"""``iglnav benchmark``: every agent on one regenerable free-view benchmark, plus the Habitat ImageNav protocol.

Steps:
  1. episodes: for every scene (procedural apartments ``builtin:apartment-{11,12,13}`` and the Replica office0 mesh
     when given) and every protocol (``freeview-narrow``, ``freeview-wide``; ``habitat`` for the second table),
     ``iglnav episodes SCENE --protocol P --n N --seed S`` with ``S = episode_seed + 10 * scene index + protocol
     index`` (``episode_seed`` 1000 unless given; the seeds are written to ``DIR/benchmark.json`` so anyone can
     regenerate the files);
  2. each agent over each episode file through :func:`iglnav_geo.pipelines.navigate_eval.evaluate` (same workers,
     same engine, ``--resume`` honoured per file) into ``DIR/runs/AGENT/FILE/``;
  3. tables: the paper's layout (rows = agents; Easy / Medium / Hard / Overall x SR / SPL for the narrow and the
     wide FOV), the Habitat table, and per scene source, as ``DIR/benchmark.json`` and ``DIR/benchmark.md``, and
     every episode of every row as one line of ``DIR/episodes.csv`` (:func:`benchmark_report.write_csv`).
Rows besides the agents' own: ``AGENT@pose-none`` (``pose_none``: the agent tracks itself) and
``AGENT@goal-depth`` (``goal_depth_agents``: the goal photos come with their depth, the paper's main setting).
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

from iglnav_geo.errors import ConfigError

SCENES = ("builtin:apartment-11", "builtin:apartment-12", "builtin:apartment-13")
FREEVIEW = ("freeview-narrow", "freeview-wide")
AGENTS = ("igl", "frontier", "match-only", "oracle")


def _slug(scene: str) -> str:
    return scene.replace("builtin:", "").replace("/", "_") if scene.startswith("builtin:") else Path(scene).stem


def plan(scenes: list, n_per: int, habitat_n: int, episode_seed: int = 1000) -> list[dict]:
    out = []
    for si, sc in enumerate(scenes):
        for pi, pr in enumerate(FREEVIEW + (("habitat",) if habitat_n > 0 else ())):
            out.append({"scene": sc, "protocol": pr, "n": habitat_n if pr == "habitat" else n_per,
                        "seed": episode_seed + 10 * si + pi, "file": f"{_slug(sc)}_{pr}.json.gz"})
    return out


def _cell(rows: list, key: str, val) -> dict:
    # an episode that raised counts as a failure (it did not reach the goal); how many did is reported beside
    sel = [r for r in rows if val is None or r.get(key) == val]
    if not sel:
        return {"episodes": 0, "sr": None, "spl": None, "errors": 0}
    ok = [r for r in sel if r.get("error") is None]
    return {"episodes": len(sel), "sr": sum(r["success"] for r in ok) / len(sel),
            "spl": sum(r["spl"] for r in ok) / len(sel), "errors": len(sel) - len(ok)}


def tables(rows_by_agent: dict) -> dict:
    """``{"freeview": {agent: {narrow|wide: {easy|medium|hard|overall: {sr, spl, episodes}}}}, "habitat": {...},
    "by_scene_source": {agent: {source: {...}}}}``."""
    out = {"freeview": {}, "habitat": {}, "by_scene_source": {}}
    for agent, rows in rows_by_agent.items():
        fv = [r for r in rows if r.get("protocol") in FREEVIEW]
        out["freeview"][agent] = {
            fov: {d: _cell([r for r in fv if r.get("fov_split") == fov], "difficulty", None if d == "overall" else d)
                  for d in ("easy", "medium", "hard", "overall")} for fov in ("narrow", "wide")}
        hb = [r for r in rows if r.get("protocol") == "habitat"]
        out["habitat"][agent] = {d: _cell(hb, "difficulty", None if d == "overall" else d)
                                 for d in ("easy", "medium", "hard", "overall")}
        out["by_scene_source"][agent] = {src: _cell(fv, "scene_source", src)
                                         for src in sorted({r.get("scene_source") for r in fv
                                                            if r.get("scene_source")})}
    return out


def markdown(t: dict, meta: dict) -> str:
    def f(c, k):
        v = c[k]
        return "-" if v is None else (f"{100 * v:.1f}" if k == "sr" else f"{v:.2f}")

    L = [f"# Benchmark ({meta['episodes_freeview']} free-view episodes, {meta['episodes_habitat']} Habitat ImageNav; "
         f"agent_pose {meta['agent_pose']}" + ("" if meta.get("complete", True) else "; PARTIAL: files every agent "
                                               "has finished") + ")", "",
         "Free-view protocol (NRNS motion: 0.25 m / 15 deg, HFOV 120 deg agent, 500 steps, success within 1 m "
         "Euclidean, no STOP needed). SR in %, SPL in [0, 1].", ""]
    head = "| agent | " + " | ".join(f"{fov} {d} SR | {fov} {d} SPL" for fov in ("narrow", "wide")
                                      for d in ("Easy", "Medium", "Hard", "Overall")) + " |"
    L += [head, "|---" * (1 + 16) + "|"]
    for agent, v in t["freeview"].items():
        L.append(f"| {agent} | " + " | ".join(f"{f(v[fov][d], 'sr')} | {f(v[fov][d], 'spl')}" for fov in
                                              ("narrow", "wide") for d in ("easy", "medium", "hard", "overall")) + " |")
    if any(v["overall"]["episodes"] for v in t["habitat"].values()):
        L += ["", "Habitat ImageNav (0.25 m / 10 deg, 256x256 HFOV 90, 1000 steps, STOP required, success within 1 m "
              "geodesic).", "", "| agent | Easy SR | Easy SPL | Medium SR | Medium SPL | Hard SR | Hard SPL | "
              "Overall SR | Overall SPL |", "|---" * 9 + "|"]
        for agent, v in t["habitat"].items():
            L.append(f"| {agent} | " + " | ".join(f"{f(v[d], 'sr')} | {f(v[d], 'spl')}"
                                                  for d in ("easy", "medium", "hard", "overall")) + " |")
    L += ["", "Free-view, per scene source:", "",
          "| agent | source | episodes | SR | SPL |", "|---|---|---:|---:|---:|"]
    for agent, v in t["by_scene_source"].items():
        for src, c in v.items():
            L.append(f"| {agent} | {src} | {c['episodes']} | {f(c, 'sr')} | {f(c, 'spl')} |")
    return "\n".join(L) + "\n"


def _label(agent: str, pose: str, goal_depth: bool = False) -> str:
    return (agent if pose == "gt" else f"{agent}@pose-{pose}") + ("@goal-depth" if goal_depth else "")


def _job(job: dict) -> dict:
    """One (episode file, agent, pose) evaluation: runs in a pool worker (or here); returns its rows."""
    from iglnav_geo.pipelines.navigate_eval import evaluate

    res = evaluate(job["episodes"], job["agent"], job["out"], workers=job["workers"],
                   ray_address=job.get("ray_address"), resume=job["resume"], seed=job["seed"], limit=job["limit"],
                   agent_pose=job["pose"], progress=job.get("progress"), plots=True,
                   goal_depth=True if job.get("goal_depth") else None)
    return {"label": job["label"], "file": job["file"], "protocol": job["protocol"],
            "rows": [dict(r, protocol=job["protocol"]) for r in res["episodes"]]}


def cost(rows_by_agent: dict, full_counts: dict, planned_counts: Optional[dict] = None) -> dict:
    """Measured seconds per episode (single-threaded workers, the row's wall time) per agent and, scaled to the
    full benchmark's episode counts (every episode of every file), its CPU cost: what the whole benchmark would
    take on one core; ``planned_run_cpu_hours`` the same for this run's plan (``limit`` honoured)."""
    out = {}
    for a, rows in rows_by_agent.items():
        secs = [r["seconds"] for r in rows if r.get("seconds") is not None]
        by_ok = {k: [r["seconds"] for r in rows if r.get("seconds") is not None and bool(r.get("success")) == k]
                 for k in (True, False)}
        mean = sum(secs) / len(secs) if secs else None
        out[a] = {"episodes": len(secs), "seconds_total": sum(secs), "seconds_per_episode": mean,
                  "seconds_per_success": (sum(by_ok[True]) / len(by_ok[True])) if by_ok[True] else None,
                  "seconds_per_failure": (sum(by_ok[False]) / len(by_ok[False])) if by_ok[False] else None,
                  "steps_per_episode": (sum(r.get("steps") or 0 for r in rows) / len(rows)) if rows else None,
                  "full_benchmark_cpu_hours": None if mean is None else mean * sum(full_counts.values()) / 3600,
                  "planned_run_cpu_hours": None if mean is None else
                  mean * sum((planned_counts or full_counts).values()) / 3600}
    return out


def run(out_dir: str, agents=AGENTS, n_per: int = 13, habitat_n: int = 6, replica: Optional[str] = None,
        scenes=SCENES, workers: int = 1, ray_address: Optional[str] = None, resume: bool = False, seed: int = 0,
        agent_pose: str = "gt", limit: Optional[int] = None, progress: Optional[Callable] = None,
        pose_none: tuple = (), dry_run: bool = False, goal_depth_agents: tuple = (), episode_seed: int = 1000) -> dict:
    """The benchmark (module docstring). ``pose_none``: agents also run under ``agent_pose: none`` (rows
    ``AGENT@pose-none``: the agent tracks itself); ``goal_depth_agents``: agents also run with the goal's depth
    (rows ``AGENT@goal-depth``). With ``workers > 1`` and no Ray, whole (file, agent) jobs run in
    ``workers`` processes; the tables are rewritten after every job over the files that every agent has finished
    (``meta.complete`` false until all have), so a run cut short still compares like with like. ``dry_run``: only
    the episode files and the plan. ``episode_seed``: the seed of the first scene's narrow file (fresh episodes
    on scenes used before)."""
    from iglnav_geo.io_utils import atomic_write_json

    _check_run(tuple(agents) + tuple(goal_depth_agents), agent_pose, pose_none, limit)
    scenes = list(scenes) + ([str(Path(replica).resolve())] if replica else [])
    if replica and not Path(replica).is_file():
        raise ConfigError("Replica mesh not found", str(replica), "a mesh file such as office0_mesh.ply")
    out = Path(out_dir)
    files = _episode_files(out, scenes, n_per, habitat_n, episode_seed)
    runs = [(a, agent_pose, False) for a in agents] + \
        [(a, "none", False) for a in pose_none if agent_pose != "none"] + \
        [(a, agent_pose, True) for a in goal_depth_agents]
    labels = [_label(*r) for r in runs]
    order = _file_order(files, scenes)
    jobs = [{"episodes": str(out / "episodes" / f["file"]), "file": f["file"], "protocol": f["protocol"],
             "agent": a, "pose": pose, "goal_depth": gd, "label": _label(a, pose, gd), "seed": seed,
             "limit": limit, "resume": resume, "out": str(out / "runs" / _label(a, pose, gd) / f["file"].split(".")[0]),
             "workers": workers if ray_address else 1, "ray_address": ray_address}
            for f in order for a, pose, gd in runs]
    full = {f["file"]: (min(limit, f["episodes"]) if limit else f["episodes"]) for f in files}
    meta = {"agents": labels, "scenes": scenes,
            "files": [{k: v for k, v in f.items() if k != "generated"} for f in files],
            "agent_pose": agent_pose, "pose_none": list(pose_none), "seed": seed, "limit": limit,
            "episodes_planned": {"freeview": sum(v for k, v in full.items() if any(p in k for p in FREEVIEW)),
                                 "habitat": sum(v for k, v in full.items() if "habitat" in k)},
            "regenerate": [f"iglnav episodes {f['scene']} --protocol {f['protocol']} --n {f['n']} "
                           f"--seed {f['seed']} --out {f['file']}" for f in files]}
    if dry_run:
        result = {"meta": {**meta, "complete": False, "dry_run": True}, "jobs": len(jobs)}
        atomic_write_json(out / "benchmark_plan.json", result)
        return result
    done: dict = {}  # (label, file) -> rows
    for r in _run_jobs(jobs, workers, ray_address, progress):
        done[(r["label"], r["file"])] = r["rows"]
        _write_tables(out, meta, files, order, labels, done, full, final=False)
    return _write_tables(out, meta, files, order, labels, done, full, final=True)


def _check_run(agents, agent_pose: str, pose_none: tuple, limit: Optional[int]) -> None:
    """Refuse an unknown agent pose or agent, agents that cannot track themselves run unposed, and a limit below
    one."""
    from iglnav_geo.navigate.agents import agent_names

    if agent_pose not in ("gt", "none"):
        raise ConfigError(f"agent_pose '{agent_pose}'", "agent_pose",
                          "gt (the simulator's camera pose) or none (igl / frontier track themselves)")
    tracking = {"igl", "frontier", "explore"}
    if agent_pose == "none" and set(agents) - tracking:
        raise ConfigError(f"agents {sorted(set(agents) - tracking)} need posed frames",
                          "agents", "igl, frontier or explore with agent_pose none")
    if set(pose_none) - tracking:
        raise ConfigError(f"agents {sorted(set(pose_none) - tracking)} cannot track themselves", "pose_none",
                          "igl, frontier or explore")
    for a in list(agents) + list(pose_none):
        if a not in agent_names():
            raise ConfigError(f"unknown agent '{a}'", "agents", f"names from {', '.join(agent_names())}")
    if limit is not None and limit < 1:
        raise ConfigError(f"limit is {limit}", "limit", "a positive number")


def _episode_files(out: Path, scenes: list, n_per: int, habitat_n: int, episode_seed: int = 1000) -> list[dict]:
    """The :func:`plan`'s files in ``out/episodes``, each generated unless it exists, with its episode counts."""
    from iglnav_geo.pipelines.episodes import generate
    from iglnav_geo.sim.episodes import load_episodes

    (out / "episodes").mkdir(parents=True, exist_ok=True)
    files = plan(scenes, n_per, habitat_n, episode_seed)
    for f in files:
        p = out / "episodes" / f["file"]
        if not p.exists():
            f["generated"] = generate(f["scene"], f["protocol"], f["n"], f["seed"], str(p))
        eps = load_episodes(p).episodes
        f["episodes"] = len(eps)
        f["by_difficulty"] = {d: sum(e.difficulty == d for e in eps) for d in ("easy", "medium", "hard")}
    return files


def _file_order(files: list, scenes: list) -> list[dict]:
    """The order the files run in: free-view files first, interleaved so that a run cut short covers every scene
    and both FOVs early (scene 0 narrow, scene 1 wide, scene 2 narrow, ..., then the other FOV of each), Habitat
    last; every agent on a file before the next file."""
    fv = {(f["scene"], f["protocol"]): f for f in files if f["protocol"] in FREEVIEW}
    return [fv[(sc, FREEVIEW[(i + s) % 2])] for i in range(2) for s, sc in enumerate(scenes)] + \
        [f for f in files if f["protocol"] not in FREEVIEW]


def _run_jobs(jobs: list, workers: int, ray_address: Optional[str], progress: Optional[Callable]):
    """Each job's result as it finishes: in ``workers`` spawned processes (no Ray), else here one after the
    other (``progress`` counts the rows, or goes to the evaluation)."""
    if workers > 1 and not ray_address:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        from iglnav_geo.pipelines.navigate_eval import one_thread

        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                 initializer=one_thread) as ex:
            futs = [ex.submit(_job, j) for j in jobs]
            for fut in as_completed(futs):
                r = fut.result()
                if progress is not None:
                    progress(len(r["rows"]))
                yield r
    else:
        for j in jobs:
            yield _job({**j, "progress": progress})


def _write_tables(out: Path, meta: dict, files: list, order: list, labels: list, done: dict, full: dict,
                  final: bool) -> dict:
    """``benchmark.json`` and ``benchmark.md`` over the files every agent has finished (``done``: (label, file) ->
    rows); returns the ``benchmark.json`` object."""
    from iglnav_geo.io_utils import atomic_write_json, atomic_write_text

    full_files = [f["file"] for f in order if all((lb, f["file"]) in done for lb in labels)]
    rows_by_agent = {lb: [r for fn in full_files for r in done[(lb, fn)]] for lb in labels}
    t = tables(rows_by_agent)
    some = next(iter(rows_by_agent.values()), [])
    m = {**meta, "complete": final, "files_done": full_files,
         "episodes_freeview": sum(1 for r in some if r["protocol"] in FREEVIEW),
         "episodes_habitat": sum(1 for r in some if r["protocol"] == "habitat"),
         "episodes_run": [{"file": fn, "episode_ids": [r["episode_id"] for r in done[(labels[0], fn)]]}
                          for fn in full_files]}
    every = {f["file"]: f["episodes"] for f in files}
    result = {"meta": m, "tables": t, "cost": cost(rows_by_agent, every, full),
              "errors": {a: sum(1 for r in rows if r.get("error")) for a, rows in rows_by_agent.items()}}
    atomic_write_json(out / "benchmark.json", result)
    atomic_write_text(out / "benchmark.md", markdown(t, m))
    _write_csv(out, done)
    return result


def _write_csv(out: Path, done: dict) -> None:
    """``DIR/episodes.csv``: every finished episode of every row (the report's per-episode columns)."""
    from iglnav_geo.pipelines.benchmark_report import row_from_results, write_csv

    rows = [row_from_results(r, lb, fn.split(".")[0], r.get("protocol")) for (lb, fn), rs in done.items()
            for r in rs]
    if rows:
        write_csv(rows, out / "episodes.csv")

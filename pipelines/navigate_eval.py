"""Parallel evaluation of an agent over an episode file: local processes or a Ray cluster, one code path.

``evaluate`` reads as its list of steps:
  1. load the episode file, resolve the protocol and the config; with ``resume`` check that DIR was made by the
     same config, and skip every episode whose ``DIR/episodes/ID.json`` exists (written atomically, so a killed
     run leaves whole files or none);
  2. run the remaining episodes through the existing episode runner (``run_episode``), each as an independent
     task: a fresh agent seeded from ``(seed, episode index)`` and a fresh simulator seeded the same way, so the
     results do not depend on the number of workers, on the engine or on the order;
     tasks go to ``workers`` local processes (``concurrent.futures``, spawn) or, with ``ray_address``, to Ray
     (``"local"`` starts a private Ray instance on this machine; anything else is ``ray.init(address=...)``);
  3. a task that raises is recorded as an error row (its message and the exception type) and the others go on;
  4. per episode: ``DIR/episodes/ID.json`` (metrics, agent report, seconds) and ``DIR/episodes/ID.png``
     (trajectory on the agent's BEV map, with frontiers, the S_a heat map, the goal and the estimated goal);
  5. ``DIR/results.json`` (summary + every row + config), ``DIR/summary.json`` and ``DIR/summary.md`` (tables by
     protocol, difficulty, path type, FOV split, scene source). ``DIR/run.json`` says ``running`` until the end,
     then ``complete`` (``interrupted`` after Ctrl-C, with the count finished: ``resume`` continues it): a partial
     directory is never mistaken for a finished one.
"""
from __future__ import annotations

import math
import os
import time
import traceback
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from iglnav_geo.errors import ConfigError, IglnavError

RESULTS_VERSION = 1


def runner_module():
    """The episode runner's module (``run_episode``, ``goal_for``)."""
    import importlib

    return importlib.import_module("iglnav_geo.pipelines.run_episodes")


def _runner():
    return runner_module().run_episode


def episode_seed(seed: int, index: int) -> int:
    """The per-episode seed: the same whatever the worker that runs it (31 bits: OpenCV takes a C int)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0] >> 1)


def scene_source(scene_id: str) -> str:
    """``procedural`` for built-in apartments, else the mesh's file stem (``office0_mesh`` for Replica)."""
    if scene_id.startswith("builtin:"):
        return "procedural"
    return Path(scene_id).stem


# ---------------------------------------------------------------------------------------------- one task
_CACHE: dict = {}


def _episode_set(path: str):
    from iglnav_geo.sim.episodes import load_episodes

    key = ("episodes", path)
    if key not in _CACHE:
        _CACHE[key] = load_episodes(path)
    return _CACHE[key]


def _scene(scene_id: str, up_axis):
    from iglnav_geo.sim.scenes import load_scene

    key = ("scene", scene_id)
    if key not in _CACHE:
        _CACHE[key] = load_scene(scene_id, up_axis=up_axis if not scene_id.startswith("builtin:") else None)
    return _CACHE[key]


def goal_error(T_est, T_true) -> dict:
    """Position (3D and ground-plane) and rotation error of an estimated goal camera pose."""
    T_est, T_true = np.asarray(T_est, float), np.asarray(T_true, float)
    dR = T_est[:3, :3].T @ T_true[:3, :3]
    ang = math.degrees(math.acos(float(np.clip((np.trace(dR) - 1) / 2, -1, 1))))
    return {"position_m": float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])),
            "xy_m": float(np.linalg.norm(T_est[:2, 3] - T_true[:2, 3])), "rotation_deg": ang}


def run_task(task: dict) -> dict:
    """Run one episode (``task``: episodes path, index, agent, seed, options, out dir). Never raises: an error
    becomes a row with ``error``. Writes ``episodes/ID.json`` and ``ID.png``; returns the row."""
    from iglnav_geo.io_utils import atomic_write_json

    t0 = time.perf_counter()
    k = task["index"]
    out = Path(task["out"]) / "episodes"
    row = {"index": k, "episode_id": task["episode_id"]}
    try:
        from iglnav_geo.navigate.agents import make_agent
        from iglnav_geo.sim.motion import Simulator
        from iglnav_geo.sim.protocols import ActuationNoise, Protocol

        eps = _episode_set(task["episodes"])
        ep = eps.episodes[k]
        protocol = Protocol.from_dict(task["protocol"])
        s = episode_seed(task["seed"], k)
        scene = _scene(ep.scene_id, eps.meta.get("up_axis"))
        sim = Simulator(scene, protocol, noise=ActuationNoise() if task["noise"] else None, seed=s)
        agent = make_agent(task["agent"], protocol, seed=s, **(task.get("agent_options") or {}))
        rr = None
        if task.get("rerun"):
            from iglnav_geo.rerun_log import RerunLog

            rr = RerunLog(task["rerun"])
            agent = RerunAgent(agent, sim, ep, rr)
        try:
            run = _runner()(sim, agent, ep, where=f"{task['episodes']}: episodes[{k}]")
        finally:
            if rr is not None:
                rr.close()
                agent = agent.agent
        row.update(run.row)
        row["scene_source"] = scene_source(ep.scene_id)
        report = agent.report() if hasattr(agent, "report") else {}
        est = report.pop("goal_T_world_cam", None)
        row["agent"] = report
        # under agent_pose "none" the estimate lies in the agent's own odometry frame, not the scene's: no error
        own_frame = protocol.agent_pose == "none"
        row["goal_localization_error"] = goal_error(est, ep.goal_camera.T_world_cam) \
            if est is not None and ep.goal_camera is not None and not own_frame else None
        row["goal_estimate_frame"] = None if est is None else ("agent_odometry" if own_frame else "world")
        row["error"] = None
        row["seconds"] = time.perf_counter() - t0
        out.mkdir(parents=True, exist_ok=True)
        if task.get("plots", True):
            from iglnav_geo.pipelines.plots import episode_picture

            episode_picture(out / f"{ep.episode_id}.png", sim.grid, run.trajectory, ep, agent, est, row=row)
    except Exception as e:  # one raising episode must not stop the others: it is recorded
        if isinstance(e, IglnavError):
            row["error_args"] = [e.what, e.where, e.expected]
        row.update({"error": f"{type(e).__name__}: {e}", "error_type": type(e).__name__,
                    "traceback": traceback.format_exc(limit=6), "success": None, "spl": None,
                    "distance_to_goal": None, "seconds": time.perf_counter() - t0})
        try:
            ep = _episode_set(task["episodes"]).episodes[k]
            row.update({"difficulty": ep.difficulty, "path_type": ep.path_type, "fov_split": ep.fov_split,
                        "scene_id": ep.scene_id, "scene_source": scene_source(ep.scene_id)})
        except Exception:  # the episode file itself is unreadable here: the row keeps what it has
            pass
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / f"{task['episode_id']}.json", row)
    return row


class RerunAgent:
    """Wraps an agent for one logged episode: per step its frame (``world/agent/camera``), the path
    (``world/trajectory``), the goal camera (``world/goal/camera``, the true one; the estimate at
    ``world/goal/estimate`` once found), every ``map_every`` steps the agent's Gaussian map (``world/map``) and the
    coarse activation S_a (``bev/activation``). Everything else is the agent's own."""

    def __init__(self, agent, sim, episode, log, map_every: int = 10):
        self.agent, self.sim, self.episode, self.log, self.map_every = agent, sim, episode, log, int(map_every)
        self._k = 0

    def __getattr__(self, name):
        return getattr(self.agent, name)

    def reset(self, goal) -> None:
        self.agent.reset(goal)
        gc = self.episode.goal_camera
        self.log.set_step(0)
        if gc is not None:  # an external goal photo without a known true pose is not drawn
            self.log.goal(gc.camera, gc.T_world_cam, getattr(goal, "rgb", None))

    def act(self, obs) -> str:
        a = self.agent.act(obs)
        log, k = self.log, self._k
        log.set_step(k)
        if obs.frame is not None:
            log.frame(obs.frame)
        log.trajectory(np.array([s_.position for s_ in self.sim.trajectory]) + [0.0, 0.0, 0.05])
        gmap = getattr(self.agent, "map", None)
        if k % self.map_every == 0 and gmap is not None and len(gmap):
            log.gaussians(gmap.gaussians())
        bev = getattr(self.agent, "last_bev_score", None)
        if k % self.map_every == 0 and bev is not None:
            log.activation(np.asarray(bev[0]))
        T = getattr(self.agent, "goal_T", None)
        if T is not None:
            gc = self.episode.goal_camera
            cam = gc.camera if gc is not None else getattr(self.agent, "goal", None) and self.agent.goal.camera
            if cam is not None:
                log.camera("world/goal/estimate", cam, np.asarray(T), color=(200, 0, 200))
        self._k += 1
        return a


# ---------------------------------------------------------------------------------------------- plotting
def _map_local(tasks: list, workers: int, threads: int = 1):
    if workers == 1:
        set_threads(threads)
        for t in tasks:
            yield run_task(t)
        return
    import functools
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=functools.partial(set_threads, threads)) as ex:
        futs = [ex.submit(run_task, t) for t in tasks]
        for f in as_completed(futs):
            yield f.result()


THREAD_VARIABLES = ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                    "OPENCV_FOR_THREADS_NUM")


def set_threads(n: int) -> None:
    """Run numba, torch, OpenCV, OpenMP and BLAS at ``n`` threads in this process (0: leave them at their own
    defaults, all cores): the environment for the libraries not loaded yet, their own setting for those loaded."""
    import sys

    if n <= 0:
        return
    for k in THREAD_VARIABLES:
        # a loaded numba re-reads NUMBA_NUM_THREADS at its next compile and raises once its pool has launched with
        # another count: it is set through numba.set_num_threads below instead
        if not (k == "NUMBA_NUM_THREADS" and "numba" in sys.modules):
            os.environ[k] = str(n)
    if "numba" in sys.modules:  # first: launching numba's OpenMP layer sets the OpenMP thread count torch shares
        numba = sys.modules["numba"]
        numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]  # as render.project_kernels asks
        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)
    if "cv2" in sys.modules:
        sys.modules["cv2"].setNumThreads(n)


def one_thread() -> None:
    """Worker set-up: one thread per process (the workers are the parallelism)."""
    set_threads(1)


def ray_init(address: str, workers: int):
    """Connect to (or, for ``"local"``, start) Ray. Raises :class:`ConfigError` when Ray is missing or the
    address cannot be reached."""
    try:
        import ray
    except ImportError:
        raise ConfigError("Ray is not installed", "ray_address", "pip install -e '.[ray]'") from None
    if ray.is_initialized():
        return ray
    import logging

    logging.getLogger("ray").setLevel(logging.ERROR)
    try:
        if address == "local":
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR,
                     runtime_env={"env_vars": {k: "1" for k in THREAD_VARIABLES}})
        else:
            _probe(address)  # ray.init retries an unreachable head for minutes: refuse it at once instead
            ray.init(address=address, log_to_driver=False, logging_level=logging.ERROR)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as e:
        raise ConfigError(f"cannot reach the Ray cluster at '{address}' ({_first_sentence(e)})", "ray_address",
                          "a running Ray head (ray start --head) as HOST:PORT or ray://HOST:PORT, or 'local'") from None
    return ray


def _first_sentence(e: BaseException, limit: int = 120) -> str:
    """The first sentence of an exception's text on one line, cut at a word (Ray's messages run for lines)."""
    import re

    text = " ".join(str(e).split()) or type(e).__name__
    text = re.split(r"(?<=[.!?])\s", text, maxsplit=1)[0].rstrip(".")
    if len(text) > limit:
        text = text[:limit].rsplit(" ", 1)[0].rstrip(",;:") + " ..."
    return text


def _probe(address: str, timeout_s: float = 3.0) -> None:
    """Refuse a Ray address whose HOST:PORT accepts no TCP connection within ``timeout_s`` (``auto`` is left to
    Ray)."""
    import socket

    if address == "auto":
        return
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"Ray address '{address}' is not HOST:PORT", "ray_address",
                          "HOST:PORT or ray://HOST:PORT of a running Ray head, or 'local'")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise ConnectionError(f"no answer: {e.strerror or e}") from None


def _map_ray(tasks: list, address: str, workers: int):
    ray = ray_init(address, workers)
    remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
    pending = [remote.remote(t) for t in tasks]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for d in done:
                yield ray.get(d)
    finally:
        if address == "local":
            ray.shutdown()


# ---------------------------------------------------------------------------------------------- tables
def summarize(rows: list, protocol_name: str) -> dict:
    """:func:`iglnav_geo.metrics.aggregate` over the episodes that ran (by difficulty, path type, FOV split),
    plus ``errors`` and tables by protocol and by scene source."""
    from iglnav_geo.metrics import aggregate

    ok = [r for r in rows if r.get("error") is None]
    out = {**aggregate(ok), "errors": len(rows) - len(ok)}
    flat = ("episodes", "success_rate", "spl", "distance_to_goal")
    out["by_protocol"] = {protocol_name: {k: out[k] for k in flat}}
    sources = sorted({r.get("scene_source") for r in ok if r.get("scene_source")})
    out["by_scene_source"] = {src: {k: v for k, v in aggregate([r for r in ok if r.get("scene_source") == src]).items()
                                    if k in flat} for src in sources}
    return out


def summary_markdown(summary: dict, title: str) -> str:
    def f(v, pct=False):
        return "-" if v is None else (f"{100 * v:.1f}" if pct else f"{v:.3f}")

    lines = [f"# {title}", "", f"{summary['episodes']} episodes ran, {summary['errors']} raised an error.", ""]
    overall = {k: summary[k] for k in ("episodes", "success_rate", "spl", "distance_to_goal")}
    for section, blocks in [("overall", {"all": overall})] + \
            [(k, v) for k, v in summary.items() if k.startswith("by_")]:
        lines += [f"## {section.replace('_', ' ')}", "", "| | episodes | SR % | SPL | final distance m |",
                  "|---|---:|---:|---:|---:|"]
        for name, b in blocks.items():
            lines.append(f"| {name} | {b['episodes']} | {f(b['success_rate'], True)} | {f(b['spl'])} | "
                         f"{f(b['distance_to_goal'])} |")
        lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- the run
def evaluate(episodes_path: str, agent: str, out_dir: str, workers: int = 1, ray_address: Optional[str] = None,
             resume: bool = False, seed: int = 0, success_distance: Optional[float] = None, noise: bool = False,
             limit: Optional[int] = None, agent_options: Optional[dict] = None, plots: bool = True,
             progress: Optional[Callable] = None, agent_pose: Optional[str] = None,
             rerun: Optional[str] = None, goal_depth: Optional[bool] = None, threads: int = 1) -> dict:
    """Run ``agent`` over the episodes (see the module docstring). Returns the ``results.json`` object. With
    ``rerun`` (a ``.rrd`` path), the first episode run is logged for the rerun viewer (see :class:`RerunAgent`).
    ``threads``: numba / torch / OpenCV threads of each local worker, this process too with one worker
    (:func:`set_threads`; 0: the libraries' defaults)."""
    from iglnav_geo.io_utils import atomic_write_json
    from iglnav_geo.sim.episodes import load_episodes

    _check_args(agent, workers, limit)
    episodes_path = str(Path(episodes_path).resolve())
    eps = load_episodes(episodes_path)
    protocol = _protocol(eps, success_distance, agent_pose, goal_depth)
    chosen = eps.episodes[:limit] if limit else eps.episodes
    ids = [str(e.episode_id) for e in chosen]
    if len(set(ids)) != len(ids):
        raise ConfigError("episode ids are not unique", episodes_path, "one id per episode (results are per id)")
    out = Path(out_dir)
    config = {"version": RESULTS_VERSION, "agent": agent, "episodes_file": episodes_path, "seed": int(seed),
              "protocol": protocol.to_dict(), "actuation_noise": bool(noise), "limit": limit,
              "agent_options": agent_options or {}, "agent_pose": protocol.agent_pose}
    config = _check_output(out, config, resume)
    if ray_address and ray_address != "local":
        ray_init(ray_address, workers)  # an unreachable cluster is refused before anything is written
    out.mkdir(parents=True, exist_ok=True)
    (out / "episodes").mkdir(exist_ok=True)
    atomic_write_json(out / "config.json", config)
    atomic_write_json(out / "run.json", {"status": "running", "episodes": len(ids)})
    done = _finished_rows(out, ids) if resume else {}
    tasks = [{"episodes": episodes_path, "index": k, "episode_id": i, "agent": agent, "seed": int(seed),
              "protocol": protocol.to_dict(), "noise": bool(noise), "agent_options": agent_options or {},
              "out": str(out), "plots": plots} for k, i in enumerate(ids) if i not in done]
    if rerun and tasks:
        tasks[0]["rerun"] = str(Path(rerun).resolve())
    t0 = time.perf_counter()
    stream = _map_ray(tasks, ray_address, workers) if ray_address else _map_local(tasks, workers, threads)
    _collect(stream, done, progress, out, len(ids))
    rows = [done[i] for i in ids]
    _raise_if_none_ran(rows, out, len(ids))
    summary = summarize(rows, protocol.name)
    head = {"agent": agent, "protocol": protocol.name, "episodes": len(rows),
            "success_distance_m": protocol.success_distance_m, "success_metric": protocol.success_metric,
            "stop_required": protocol.stop_required, "resumed": len(ids) - len(tasks),
            "workers": workers, "engine": "ray" if ray_address else "local", "wall_seconds": time.perf_counter() - t0}
    results = {"summary": {**summary, **head}, "episodes": rows, "config": config, "provenance": provenance()}
    _write_results(out, results, summary, f"{agent} on {Path(episodes_path).name} ({protocol.name}, {len(rows)} "
                                          "episodes)", len(ids))
    return results


def _check_args(agent: str, workers: int, limit: Optional[int]) -> None:
    """Refuse an unknown agent, fewer than one worker or a limit below one."""
    from iglnav_geo.navigate.agents import agent_names

    if agent not in agent_names():
        raise ConfigError(f"unknown agent '{agent}'", "agent", f"one of {', '.join(agent_names())}")
    if workers < 1:
        raise ConfigError(f"workers is {workers}", "workers", "a number of worker processes >= 1")
    if limit is not None and limit < 1:
        raise ConfigError(f"limit is {limit}", "limit", "a positive number")


def _protocol(eps, success_distance: Optional[float], agent_pose: Optional[str], goal_depth: Optional[bool]):
    """The episode file's protocol (``nrns`` for files without one) with the run's success distance, agent pose
    and goal depth."""
    from dataclasses import replace

    from iglnav_geo.sim.protocols import get_protocol

    protocol = (eps.protocol if "protocol" in eps.meta else get_protocol("nrns")).with_success_distance(
        success_distance)
    if agent_pose is not None and agent_pose != protocol.agent_pose:
        protocol = replace(protocol, agent_pose=agent_pose).validate()  # "none": frames reach the agent unposed
    if goal_depth is not None and bool(goal_depth) != protocol.goal_depth:
        protocol = replace(protocol, goal_depth=bool(goal_depth)).validate()  # RGB-D goal photos
    return protocol


def _check_output(out: Path, config: dict, resume: bool) -> dict:
    """``config`` as it reads back from ``out/config.json``; refuses a folder holding an earlier run unless
    ``resume``, and a resume with another configuration (the episode limit may change)."""
    import json

    from iglnav_geo.io_utils import json_default

    config = json.loads(json.dumps(config, default=json_default))  # as it reads back from config.json
    cfg_path = out / "config.json"
    if cfg_path.exists():
        old = json.loads(cfg_path.read_text())
        if not resume:
            raise ConfigError("output folder holds an earlier run", str(out),
                              "a new folder, or --resume to continue that run")
        if {k: v for k, v in old.items() if k != "limit"} != {k: v for k, v in config.items() if k != "limit"}:
            raise ConfigError("resuming with a different configuration", str(cfg_path),
                              "the same agent, episode file, seed, protocol and options as the earlier run")
    return config


def _finished_rows(out: Path, ids: list) -> dict:
    """The rows of the episodes an earlier run finished (``out/episodes/ID.json``), by id."""
    import json

    done = {}
    for i in ids:
        p = out / "episodes" / f"{i}.json"
        if p.exists():
            try:
                done[i] = json.loads(p.read_text())
            except ValueError:  # cannot happen with atomic writes; a hand-damaged file is re-run
                pass
    return done


def _collect(stream, done: dict, progress: Optional[Callable], out: Path, n: int) -> None:
    """The rows of ``stream`` into ``done`` by id; on Ctrl-C ``out/run.json`` says how many of the ``n``
    episodes finished (they are on disk: ``resume`` continues) before the interrupt goes on."""
    from iglnav_geo.io_utils import atomic_write_json

    try:
        for row in stream:
            done[row["episode_id"]] = row
            if progress is not None:
                progress(1)
    except KeyboardInterrupt:  # the finished episodes are on disk: say so, and that --resume continues
        atomic_write_json(out / "run.json", {"status": "interrupted", "episodes": n, "finished": len(done)})
        raise


def _raise_if_none_ran(rows: list, out: Path, n: int) -> None:
    """When every episode raised the same kind of input error, mark the run failed and raise that error once."""
    failed = [r for r in rows if r.get("error")]
    if failed and len(failed) == len(rows) and failed[0].get("error_args"):
        # nothing ran: the input is at fault (unreachable goals, a scene that cannot be loaded): say so once
        import iglnav_geo.errors as errors
        from iglnav_geo.io_utils import atomic_write_json

        atomic_write_json(out / "run.json", {"status": "failed", "episodes": n, "error": failed[0]["error"]})
        raise getattr(errors, failed[0]["error_type"], IglnavError)(*failed[0]["error_args"])


def _write_results(out: Path, results: dict, summary: dict, title: str, n: int) -> None:
    """``summary.json``, ``summary.md`` and ``results.json``, then ``run.json`` marked complete."""
    from iglnav_geo.io_utils import atomic_write_json, atomic_write_text

    atomic_write_json(out / "summary.json", results["summary"])
    atomic_write_text(out / "summary.md", summary_markdown(summary, title))
    atomic_write_json(out / "results.json", results)
    atomic_write_json(out / "run.json", {"status": "complete", "episodes": n})


def provenance() -> dict:
    """When, from which commit, on which CPU and by which command a results file was made."""
    import datetime
    import platform
    import subprocess
    import sys

    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).resolve().parent,
                                capture_output=True, text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {"date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"), "commit": commit,
            "cpu": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
            "command": " ".join(["iglnav", *sys.argv[1:]]) if Path(sys.argv[0]).name == "iglnav" else None}


def is_complete(out_dir) -> bool:
    """True only for a folder whose run finished (``run.json`` says complete and ``results.json`` exists)."""
    import json

    p = Path(out_dir) / "run.json"
    try:
        return json.loads(p.read_text()).get("status") == "complete" and (Path(out_dir) / "results.json").exists()
    except (OSError, ValueError):
        return False


__all__ = ["evaluate", "run_task", "summarize", "summary_markdown", "is_complete", "episode_seed", "IglnavError"]

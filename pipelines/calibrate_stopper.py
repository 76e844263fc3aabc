"""Calibrate the stopper's tau on simulator episodes and measure its precision / recall.

For every episode of an episode file: the map is an exploration of the scene (the oracle paths of all episodes,
look-arounds every ``explore_step_m``, as ``eval-localization --episodes`` builds it), the goal photo is rendered
with the episode's goal camera, and the stopper is asked at agent poses along the oracle path (several yaws at each
sample, the agent's camera height, pitch 0) and at poses elsewhere on the navigable floor. The truth for a pose is
:func:`iglnav_geo.localize.stopper.goal_in_view`: the goal position within 2 m and at least 30% of the goal
view's points inside the agent's image. ``sweep`` gives precision / recall / F1 for every tau; ``choose_tau``
the tau of the highest recall whose precision reaches ``min_precision`` on the calibration set (else the best F1);
``with_pose_check`` the same figures for the stopper's full rule (``inliers > tau`` and its pose check).
:func:`calibrate_files` runs all of it on episode files a user made (``iglnav calibrate stopper``).
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np


def stopper_samples(episodes_file: str, per_path: int = 6, yaws: int = 4, far: int = 4, seed: int = 0,
                    map_options: Optional[dict] = None, stopper_options: Optional[dict] = None, progress=None,
                    explore_step_m: float = 1.0, explore_yaws: int = 6) -> list[dict]:
    """One row per (episode, agent pose): inliers, matches, the pose check (``Stopper.check``'s ``info["pose"]``),
    the truth (in view, distance, overlap)."""
    from iglnav_geo.localize.stopper import Stopper, StopperConfig, goal_in_view
    from iglnav_geo.localize.types import GoalImage
    from iglnav_geo.pipelines.eval_localization import EvalConfig, build_map, explore_frames
    from iglnav_geo.sim.episodes import load_episodes
    from iglnav_geo.sim.motion import Simulator, camera_pose
    from iglnav_geo.sim.scenes import load_scene
    from iglnav_geo.sim.sensor import render_rgbd

    rng = np.random.default_rng(seed)
    es = load_episodes(episodes_file)
    stopper_config = StopperConfig(**(stopper_options or {})).validate()
    protocol = es.protocol
    rows = []
    by_scene: dict = {}
    for ep in es.episodes:
        by_scene.setdefault(ep.scene_id, []).append(ep)
    for scene_id, eps in by_scene.items():
        scene = load_scene(scene_id)
        sim = Simulator(scene, protocol)
        frames = explore_frames(sim, eps, explore_step_m, explore_yaws)
        gmap = build_map(frames, EvalConfig(map=dict(map_options or {})), progress)
        stopper = Stopper(gmap.gaussians(), stopper_config)
        agent_cam = sim.camera
        free = np.argwhere(sim.grid.navigable)
        for ep in eps:
            gc = ep.goal_camera
            rgb, depth = render_rgbd(scene, gc.camera, gc.T_world_cam, protocol.max_depth_m)
            goal = GoalImage(rgb, None, gc.camera, name=f"episode-{ep.episode_id}")
            path = sim.grid.geodesic(ep.goal_position[:2]).grid_path(ep.start_position[:2])
            if len(path) == 0:
                continue
            # positions along the last part of the oracle path (the agent approaching the goal) and elsewhere
            pick = np.linspace(len(path) - 1, max(0, len(path) // 3), per_path).astype(int)
            poses = []
            for i in pick:
                for k in range(yaws):
                    yaw = ep.goal_yaw + 2 * math.pi * k / yaws + rng.uniform(-0.3, 0.3)
                    poses.append(("path", path[i], yaw))
            for _ in range(far):
                xy = sim.grid.cell_to_world(free[rng.integers(len(free))])
                poses.append(("random", xy, rng.uniform(-math.pi, math.pi)))
            for kind, xy, yaw in poses:
                T = camera_pose(np.array([xy[0], xy[1], sim.grid.floor_z]), yaw, protocol.camera_height_m)
                t0 = time.perf_counter()
                dec = stopper.check(goal, T)
                truth, dist, ov = goal_in_view(gc.T_world_cam, T, depth, gc.camera, agent_cam)
                rows.append({"episode_id": ep.episode_id, "scene_id": scene_id, "kind": kind, "inliers": dec.inliers,
                             "matches": dec.matches, "pose": dec.info.get("pose"), "in_view": bool(truth),
                             "distance_m": dist, "overlap": ov,
                             "seconds": time.perf_counter() - t0})
    return rows


def sweep(rows: list[dict], taus=range(0, 101)) -> list[dict]:
    inl = np.array([r["inliers"] for r in rows])
    gt = np.array([r["in_view"] for r in rows], bool)
    out = []
    for tau in taus:
        fire = inl > tau
        tp, fp, fn = int((fire & gt).sum()), int((fire & ~gt).sum()), int((~fire & gt).sum())
        p = tp / (tp + fp) if tp + fp else 1.0
        r = tp / (tp + fn) if tp + fn else 0.0
        out.append({"tau": int(tau), "precision": p, "recall": r, "f1": 2 * p * r / (p + r) if p + r else 0.0,
                    "fires": int(fire.sum())})
    return out


def choose_tau(table: list[dict], min_precision: float = 0.9) -> dict:
    """The sweep row of the highest recall (ties: the smallest tau) whose precision reaches ``min_precision``
    with at least one firing; where none does, the row of the best F1."""
    ok = [t for t in table if t["precision"] >= min_precision and t["fires"] > 0]
    if ok:
        return max(ok, key=lambda t: (t["recall"], -t["tau"]))
    return max(table, key=lambda t: t["f1"])


def evaluate(rows: list[dict], tau: int) -> dict:
    """The figures at ``tau``: precision, recall, F1, firings, samples, samples in view, median seconds a check."""
    (t,) = sweep(rows, [tau])
    gt = sum(r["in_view"] for r in rows)
    return {**t, "samples": len(rows), "in_view": int(gt),
            "seconds_per_check": float(np.median([r["seconds"] for r in rows])) if rows else None}


def with_pose_check(rows: list[dict], tau: int, min_pose_inliers: int, max_distance_m: float) -> dict:
    """Precision / recall of the stopper's full rule on ``rows``: fire when ``inliers > tau`` and, unless
    ``min_pose_inliers`` is 0, the pose check's inliers reach ``min_pose_inliers`` and its goal camera lies within
    ``max_distance_m`` (as :meth:`Stopper.check` decides)."""
    F = np.array([r["inliers"] for r in rows], dtype=np.int64)
    pose = [r.get("pose") or {} for r in rows]
    P = np.array([p.get("inliers", 0) for p in pose], dtype=np.int64)
    D = np.array([p.get("distance_m") if p.get("distance_m") is not None else np.inf for p in pose], float)
    gt = np.array([r["in_view"] for r in rows], bool)
    fire = F > tau
    if min_pose_inliers > 0:
        fire &= (P >= min_pose_inliers) & (D <= max_distance_m)
    tp, fp, fn = int((fire & gt).sum()), int((fire & ~gt).sum()), int((~fire & gt).sum())
    p = tp / (tp + fp) if tp + fp else 1.0
    r = tp / (tp + fn) if tp + fn else 0.0
    return {"tau": int(tau), "min_pose_inliers": int(min_pose_inliers), "max_distance_m": float(max_distance_m),
            "precision": p, "recall": r, "f1": 2 * p * r / (p + r) if p + r else 0.0, "fires": int(fire.sum())}


def summarize(rows: list[dict], min_precision: float = 0.9, stopper_options: Optional[dict] = None) -> dict:
    """The sweep over tau, the chosen tau's figures (:func:`evaluate`) and those of the full rule at it
    (:func:`with_pose_check`, with the pose check of ``stopper_options`` over the defaults)."""
    from iglnav_geo.localize.stopper import StopperConfig

    sc = StopperConfig(**(stopper_options or {}))
    table = sweep(rows)
    tau = choose_tau(table, min_precision)["tau"]
    return {"sweep": table, "chosen": evaluate(rows, tau),
            "with_pose_check": with_pose_check(rows, tau, sc.min_pose_inliers, sc.max_distance_m)}


def calibrate_files(episode_files: Sequence[str], per_path: int = 6, yaws: int = 4, far: int = 4, seed: int = 0,
                    map_options: Optional[dict] = None, stopper_options: Optional[dict] = None,
                    min_precision: float = 0.9, explore_step_m: float = 1.0, explore_yaws: int = 6,
                    progress: Optional[Callable] = None) -> dict:
    """:func:`stopper_samples` on every episode file (made with ``iglnav episodes``), pooled, then
    :func:`summarize`. Returns ``{"tau": chosen tau, "chosen", "with_pose_check", "sweep", "rows", "inputs"}``
    (each row names its file and protocol). Raises :class:`EpisodeError` for a missing or malformed file and
    :class:`ConfigError` for an option out of range, before any map is built."""
    from iglnav_geo.errors import ConfigError, EpisodeError
    from iglnav_geo.localize.stopper import StopperConfig
    from iglnav_geo.sim.episodes import load_episodes

    if not episode_files:
        raise ConfigError("no episode files", "EPISODES", "one or more files written by iglnav episodes")
    for name, v, lo in (("per_path", per_path, 1), ("yaws", yaws, 1), ("far", far, 0),
                        ("explore_yaws", explore_yaws, 1)):
        if int(v) != v or v < lo:
            raise ConfigError(f"{name} is {v!r}", name, f"an integer >= {lo}")
    if not 0.0 < min_precision <= 1.0:
        raise ConfigError(f"min_precision is {min_precision!r}", "min_precision", "a fraction in (0, 1]")
    if not explore_step_m > 0:
        raise ConfigError(f"explore_step_m is {explore_step_m!r}", "explore_step_m", "> 0 metres")
    try:
        StopperConfig(**(stopper_options or {})).validate()
    except TypeError as e:
        raise ConfigError(f"stopper options are not StopperConfig fields ({e})", "stopper options",
                          "fields of StopperConfig (tau, min_pose_inliers, max_distance_m, ...)") from None
    loaded = [(str(f), load_episodes(f)) for f in episode_files]   # every file checked before the first map
    for path, es in loaded:
        if not isinstance(es.meta.get("protocol"), dict):
            raise EpisodeError("episode file has no protocol (not written by iglnav episodes)", path,
                               "a file written by iglnav episodes (its agent camera and heights are needed)")
        missing = [e.episode_id for e in es.episodes if e.goal_camera is None]
        if missing:
            raise EpisodeError(f"episode {missing[0]} has no goal_camera (a goal photo file cannot be rendered "
                               "from other poses)", path, "episodes with a goal_camera pose")
    t0 = time.perf_counter()
    rows, inputs = [], []
    for path, es in loaded:
        got = stopper_samples(path, per_path=per_path, yaws=yaws, far=far, seed=seed, map_options=map_options,
                              stopper_options=stopper_options, progress=progress, explore_step_m=explore_step_m,
                              explore_yaws=explore_yaws)
        name = es.protocol.name
        rows += [{**r, "protocol": name, "file": Path(path).name} for r in got]
        inputs.append({"file": path, "protocol": name, "episodes": len(es.episodes), "samples": len(got)})
    if not rows:
        raise ConfigError("the episodes gave no stopper samples (no episode has a path from start to goal)",
                          ", ".join(str(f) for f in episode_files), "episodes with a navigable path")
    out = summarize(rows, min_precision, stopper_options)
    return {"tau": out["chosen"]["tau"], "chosen": out["chosen"], "with_pose_check": out["with_pose_check"],
            "min_precision": float(min_precision), "sweep": out["sweep"], "inputs": inputs,
            "options": {"per_path": per_path, "yaws": yaws, "far": far, "seed": seed,
                        "explore_step_m": explore_step_m, "explore_yaws": explore_yaws,
                        "map": dict(map_options or {}), "stopper": dict(stopper_options or {})},
            "seconds": time.perf_counter() - t0, "rows": rows}


def recalibrate(result_file: str, min_precision: float = 0.9, stopper_options: Optional[dict] = None) -> dict:
    """:func:`summarize` again on the samples of an earlier :func:`calibrate_files` result (``.json`` or
    ``.json.gz``; no map is built): the same keys, ``inputs`` and ``options`` carried over, ``rows_from`` added.
    Raises :class:`DataError` naming the file when it is missing or holds no samples."""
    import gzip
    import json

    from iglnav_geo.errors import ConfigError, DataError

    path = Path(result_file)
    if not path.is_file():
        raise DataError("result file not found", str(path), "a result file of iglnav calibrate stopper")
    if not 0.0 < min_precision <= 1.0:
        raise ConfigError(f"min_precision is {min_precision!r}", "min_precision", "a fraction in (0, 1]")
    try:
        raw = path.read_bytes()
        doc = json.loads(gzip.decompress(raw) if raw[:2] == b"\x1f\x8b" else raw)
    except (OSError, EOFError, UnicodeDecodeError, ValueError) as e:
        raise DataError(f"result file is not JSON ({str(e)[:80]})", str(path),
                        "a result file of iglnav calibrate stopper") from None
    rows = doc.get("rows") if isinstance(doc, dict) else None
    ok = isinstance(rows, list) and rows and all(
        isinstance(r, dict) and isinstance(r.get("inliers"), int) and isinstance(r.get("in_view"), bool)
        and isinstance(r.get("seconds"), (int, float)) for r in rows)
    if not ok:
        raise DataError("result file holds no stopper samples", f"{path}: rows",
                        'a list of {"inliers": int, "in_view": bool, "seconds": float, "pose": {...}} samples')
    t0 = time.perf_counter()
    out = summarize(rows, min_precision, stopper_options)
    return {"tau": out["chosen"]["tau"], "chosen": out["chosen"], "with_pose_check": out["with_pose_check"],
            "min_precision": float(min_precision), "sweep": out["sweep"], "inputs": doc.get("inputs", []),
            "options": {**doc.get("options", {}), "stopper": dict(stopper_options or {})}, "rows_from": str(path),
            "seconds": time.perf_counter() - t0, "rows": rows}


def calibrate(scene_ids: list, protocols: list, n: int, seed: int, folder: str, map_options: Optional[dict] = None,
              min_precision: float = 0.9) -> dict:
    """Episodes ``generate_episodes(scene, protocol, n, seed)`` per scene and protocol (written to ``folder``),
    :func:`stopper_samples` on each with the map built with ``map_options``, pooled: the sweep, the chosen tau
    and the figures at it."""
    from iglnav_geo.sim.episodes import generate_episodes, save_episodes
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene

    rows = []
    for scene_id in scene_ids:
        scene = load_scene(scene_id)
        for name in protocols:
            path = Path(folder) / f"{scene_id.split(':')[-1]}_{name}.json.gz"
            save_episodes(path, generate_episodes(scene, get_protocol(name), n, seed=seed, scene_id=scene_id))
            rows += [{**r, "protocol": name} for r in stopper_samples(str(path), map_options=map_options)]
    table = sweep(rows)
    tau = choose_tau(table, min_precision)["tau"]
    return {"rows": rows, "sweep": table, "chosen": evaluate(rows, tau)}

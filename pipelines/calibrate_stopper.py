"""Calibrate the stopper's tau on simulator episodes and measure its precision / recall.

For every episode of an episode file: the map is an exploration of the scene (the oracle paths of all episodes,
look-arounds every ``explore_step_m``, as ``eval-localization --episodes`` builds it), the goal photo is rendered
with the episode's goal camera, and the stopper is asked at agent poses along the oracle path (several yaws at each
sample, the agent's camera height, pitch 0) and at poses elsewhere on the navigable floor. The truth for a pose is
:func:`iglnav_geo.localize.stopper.goal_in_view`: the goal position within 2 m and at least 30% of the goal
view's points inside the agent's image. ``sweep`` gives precision / recall / F1 for every tau; ``choose_tau``
the smallest tau whose precision reaches ``min_precision`` on the calibration set (else the best F1).
"""
from __future__ import annotations

import math
import time
from typing import Optional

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
        stopper = Stopper(gmap.gaussians(), StopperConfig(**(stopper_options or {})))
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
    ok = [t for t in table if t["precision"] >= min_precision and t["fires"] > 0]
    if ok:
        return max(ok, key=lambda t: (t["recall"], -t["tau"]))
    return max(table, key=lambda t: t["f1"])


def evaluate(rows: list[dict], tau: int) -> dict:
    (t,) = sweep(rows, [tau])
    gt = sum(r["in_view"] for r in rows)
    return {**t, "samples": len(rows), "in_view": int(gt),
            "seconds_per_check": float(np.median([r["seconds"] for r in rows])) if rows else None}


def calibrate(scene_ids: list, protocols: list, n: int, seed: int, folder: str, map_options: Optional[dict] = None,
              min_precision: float = 0.9) -> dict:
    """Episodes ``generate_episodes(scene, protocol, n, seed)`` per scene and protocol (written to ``folder``),
    :func:`stopper_samples` on each with the map built with ``map_options``, pooled: the sweep, the chosen tau
    and the figures at it. The agent's tau (``IglConfig.stopper_tau``, 22) was read off the sweep of
    ``calibrate(["builtin:apartment-7"], ["freeview-narrow", "freeview-wide"], 8, 7, DIR, {"stride": 2})``: the
    most inliers any view overlapping the goal's by less than 10% reached (the precision-0.9 rule gives 68, at
    recall 0.03)."""
    from pathlib import Path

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

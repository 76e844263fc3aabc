"""Runnable compositions of the simulator: generate an episode file, run agents through one, draw top-down maps.

Each runner reads as its list of steps and writes its outputs atomically, the resolved config beside them.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Optional

import numpy as np


def generate(scene_spec: str, protocol_name, n: int, seed: int, out: str, up_axis: Optional[str] = None,
             success_distance: Optional[float] = None, progress: Optional[Callable] = None) -> dict:
    """Load the scene, generate ``n`` episodes, save them. Returns a JSON-able summary. ``protocol_name``: a
    protocol's name or a :class:`~iglnav_geo.sim.protocols.Protocol` (e.g. one read from a config file)."""
    from iglnav_geo.sim.episodes import generate_episodes, save_episodes
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene

    if isinstance(protocol_name, str):
        protocol = get_protocol(protocol_name, success_distance)
    else:
        protocol = protocol_name.with_success_distance(success_distance)
    scene = load_scene(scene_spec, up_axis=up_axis)
    scene_id = scene_spec if scene_spec.startswith("builtin:") else str(Path(scene_spec).resolve())
    eps = generate_episodes(scene, protocol, n, seed, scene_id=scene_id, progress=progress)
    save_episodes(out, eps)
    m = eps.meta
    return {"out": str(out), "scene": scene_id, "up_axis": m["up_axis"], "protocol": protocol.name,
            "episodes": len(eps.episodes), "requested": n, "seed": seed, "by_difficulty": m["counts"],
            "by_path_type": m["path_types"], "shortfall": m["shortfall"], "rejected": m["rejected"],
            "navigable_area_m2": m["navgrid"]["navigable_area_m2"],
            "geodesic_distance_m": {"min": min(e.geodesic_distance for e in eps.episodes),
                                    "max": max(e.geodesic_distance for e in eps.episodes)}}


def navigate(episodes_path: str, agent: str, out_dir: str, seed: int = 0, success_distance: Optional[float] = None,
             noise: bool = False, limit: Optional[int] = None, progress: Optional[Callable] = None,
             agent_pose: Optional[str] = None) -> dict:
    """Run ``agent`` through the episode file; writes ``out_dir/results.json`` and ``out_dir/config.json``.
    ``agent_pose`` (``"gt"`` | ``"noisy"`` | ``"none"``) overrides the protocol's choice of the agent's pose."""
    from iglnav_geo.io_utils import atomic_write_json
    from iglnav_geo.sim.episodes import load_episodes
    from iglnav_geo.sim.protocols import ActuationNoise
    from iglnav_geo.pipelines.run_episodes import run_episodes

    eps = load_episodes(episodes_path)
    results, _ = run_episodes(eps, agent, seed=seed, success_distance=success_distance,
                              noise=ActuationNoise() if noise else None, limit=limit, progress=progress,
                              source=str(episodes_path), agent_pose=agent_pose)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "results.json", results)
    atomic_write_json(out / "config.json", results["config"])
    return results


def topdown_image(grid, trajectory=None, start=None, goal=None, goal_T_world_cam=None, scale: int = 4,
                  path=None) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB top-down map: navigable floor light grey, obstacles dark, the geodesic ``path``
    (XY points) blue, the agent ``trajectory`` (AgentState list) orange, start green, goal red with the goal
    camera's viewing direction. North (+y) is up."""
    import cv2

    img = np.full(grid.shape + (3,), 255, dtype=np.uint8)
    if grid.floor is not None:
        img[grid.floor] = (205, 205, 205)
    if grid.obstacles is not None:
        img[grid.obstacles] = (70, 70, 70)
    img[grid.navigable] = (235, 235, 235)
    img = np.ascontiguousarray(np.repeat(np.repeat(img, scale, axis=0), scale, axis=1))

    def px(xy):
        xy = np.asarray(xy, dtype=np.float64)[..., :2]
        f = (xy - grid.origin) / grid.cell
        return np.stack([f[..., 0] * scale + scale / 2, f[..., 1] * scale + scale / 2], axis=-1)

    def pts(a):
        return np.round(px(a)).astype(np.int32).reshape(-1, 1, 2)

    if path is not None and len(path) > 1:
        cv2.polylines(img, [pts(path)], False, (60, 110, 230), max(1, scale // 2), cv2.LINE_AA)
    if trajectory:
        xy = np.array([s.position[:2] for s in trajectory])
        cv2.polylines(img, [pts(xy)], False, (245, 140, 20), max(1, scale // 2), cv2.LINE_AA)
    r = max(3, int(round(0.15 / grid.cell * scale)))
    if start is not None:
        c = tuple(int(v) for v in np.round(px(start)))
        cv2.circle(img, c, r, (40, 170, 60), -1, cv2.LINE_AA)
    if goal is not None:
        c = tuple(int(v) for v in np.round(px(goal)))
        cv2.circle(img, c, r, (220, 40, 40), -1, cv2.LINE_AA)
        if goal_T_world_cam is not None:
            z = np.asarray(goal_T_world_cam)[:3, 2]
            yaw = math.atan2(z[1], z[0])
            tip = np.asarray(goal)[:2] + 0.6 * np.array([math.cos(yaw), math.sin(yaw)])
            cv2.arrowedLine(img, c, tuple(int(v) for v in np.round(px(tip))), (220, 40, 40), max(1, scale // 2),
                            cv2.LINE_AA, tipLength=0.3)
    return np.ascontiguousarray(img[::-1])  # +y up


def write_png(path, rgb: np.ndarray) -> None:
    import cv2

    from iglnav_geo.io_utils import atomic_path

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(rgb[..., ::-1])):
            from iglnav_geo.errors import DataError

            raise DataError("could not write image", str(path), "a writable .png path")

"""How well the agent's own Gaussian map serves the stopper and the fine stage, measured at the TRUE goal pose.

For each episode the map is what an agent approaching the goal has seen: a look-around (``look_yaws`` views) at
the start, then one agent-camera frame every ``frame_every_m`` metres along the oracle path, facing along it, up to
``stop_short_m`` metres (path length) before the goal. The goal camera's true view is rendered from that map (goal
intrinsics, scaled to ``match_width``) and matched with the goal photo (ORB + F-matrix RANSAC, as the stopper).
At the true pose a correct match lands on its own pixel, so per goal:

- ``inliers``: the stopper's count; ``offset_px``: median distance of the inliers from their own pixel (a few px:
  true matches; tens: the inliers are wrong);
- ``lift_cm``: median distance of the point lifted at the rendered pixel (rendered depth) from the true surface
  point of the GOAL pixel (what a 2D-3D pose uses);
- ``pnp_cm``: the camera position error of pycolmap absolute pose on those 2D-3D pairs (None: it failed).
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np


def approach_frames(sim, ep, stop_short_m: float = 1.0, frame_every_m: float = 0.5, look_yaws: int = 12) -> list:
    """The agent-camera frames of an approach to ``ep``'s goal along its oracle path (see the module doc)."""
    from iglnav_geo.sim.motion import camera_pose

    path = sim.grid.geodesic(ep.goal_position[:2]).grid_path(ep.start_position[:2])
    if len(path) == 0:
        return []
    seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    frames = []
    for k, mark in enumerate(np.arange(0.0, max(seg[-1] - stop_short_m, 0.0) + 1e-9, frame_every_m)):
        i = min(int(np.searchsorted(seg, mark)), len(path) - 1)
        d = path[min(i + 3, len(path) - 1)] - path[i]
        yaw = math.atan2(d[1], d[0]) if np.linalg.norm(d) > 1e-6 else 0.0
        yaws = [yaw + 2 * math.pi * j / look_yaws for j in range(look_yaws)] if k == 0 else [yaw]
        for y in yaws:
            T = camera_pose(np.array([path[i][0], path[i][1], sim.grid.floor_z]), y, sim.protocol.camera_height_m)
            frames.append(sim.sensor.frame(T, index=len(frames), timestamp=float(len(frames))))
    return frames


def goal_render_check(gaussians, ep, scene, protocol, match_width: int = 320, seed: int = 0) -> dict:
    """The per-goal figures of the module doc for one map (``gaussians``) and episode."""
    from iglnav_geo.localize.fine import as_render_gaussians, render_view, resize_goal, sample_depth
    from iglnav_geo.localize.pnp import absolute_pose
    from iglnav_geo.localize.matching import make_matcher
    from iglnav_geo.sim.sensor import render_rgbd

    gc = ep.goal_camera
    T = np.asarray(gc.T_world_cam, np.float64)
    rgb, depth = render_rgbd(scene, gc.camera, T, protocol.max_depth_m)
    rgb, depth, cam = resize_goal(rgb, depth, gc.camera, min(1.0, match_width / rgb.shape[1]))
    r_rgb, r_depth, r_mask = render_view(as_render_gaussians(gaussians), cam, T)
    m = make_matcher("orb", seed=seed).match(rgb, r_rgb, None, r_mask)
    inl = np.asarray(m.inliers, bool) if len(m) else np.zeros(0, bool)
    uv_g, uv_r = np.asarray(m.uv_a, np.float64)[inl], np.asarray(m.uv_b, np.float64)[inl]
    out = {"episode_id": ep.episode_id, "difficulty": ep.difficulty, "coverage": float(r_mask.mean()),
           "inliers": int(inl.sum()), "offset_px": None, "lift_cm": None, "pnp_cm": None, "lifted": 0}
    if not len(uv_g):
        return out
    out["offset_px"] = float(np.median(np.linalg.norm(uv_g - uv_r, axis=1)))
    z_r = sample_depth(r_depth, uv_r, 0.05)
    z_g = sample_depth(depth, uv_g, np.inf)
    ok = (z_r > 0) & (z_g > 0)
    out["lifted"] = int(ok.sum())
    if not ok.any():
        return out
    P_r = cam.backproject(uv_r[ok], z_r[ok])
    out["lift_cm"] = float(np.median(np.linalg.norm(P_r - cam.backproject(uv_g[ok], z_g[ok]), axis=1)) * 100)
    res = absolute_pose(uv_g[ok], P_r @ T[:3, :3].T + T[:3, 3], cam, 4.0, False, seed)
    if res is not None:
        out["pnp_cm"] = float(np.linalg.norm(res[0][:3, 3] - T[:3, 3]) * 100)
    return out


def run(scene_id: str, protocol_name: str, n: int, seed: int, map_options: Optional[dict] = None,
        stop_short_m: float = 1.0) -> dict:
    """Episodes ``generate_episodes(scene, protocol, n, seed)``; one map per episode; rows + medians."""
    from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig
    from iglnav_geo.sim.episodes import generate_episodes
    from iglnav_geo.sim.motion import Simulator
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene

    protocol = get_protocol(protocol_name)
    scene = load_scene(scene_id)
    sim = Simulator(scene, protocol)
    rows = []
    for ep in generate_episodes(scene, protocol, n, seed=seed, scene_id=scene_id).episodes:
        gmap = GaussianMap(GaussianMapConfig(torch_threads=1, **(map_options or {})))
        for f in approach_frames(sim, ep, stop_short_m):
            gmap.integrate(f)
        rows.append({**goal_render_check(gmap.gaussians(), ep, scene, protocol), "gaussians": len(gmap)})

    def med(k):
        v = [r[k] for r in rows if r[k] is not None]
        return float(np.median(v)) if v else None

    return {"scene": scene_id, "protocol": protocol_name, "seed": seed, "map": dict(map_options or {}),
            "stop_short_m": stop_short_m, "rows": rows,
            "median": {k: med(k) for k in ("inliers", "offset_px", "lift_cm", "pnp_cm", "coverage", "gaussians")},
            "pnp_within_10cm": sum(1 for r in rows if r["pnp_cm"] is not None and r["pnp_cm"] < 10)}

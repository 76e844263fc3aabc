"""The drift experiment: how far dead reckoning (commanded steps) and odometry drift per metre travelled under
actuation noise in the simulator (a composition of the simulator, an agent, the robot loop's dead reckoning and the
odometry trackers).

The agent is ``random`` (uniform actions, it never looks) or ``explore`` (frontier exploration on ground-truth
poses: the motion an exploring igl agent makes, long straight runs and turns at walls). The tracked camera is the
protocol's agent camera (nrns / free-view: 320x240, HFOV 120 deg, 15-degree turns; habitat: 256x256, 90 deg, 10).
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable, Iterable, Optional

import numpy as np

from iglnav_geo.config import validate_config
from iglnav_geo.errors import ConfigError
from iglnav_geo.robot.loop import action_motion, dead_reckoning

AGENTS = ("random", "explore")
# method variants compared in one run: "METHOD:VARIANT" -> OdometryConfig field overrides
VARIANTS = {"nofallback": {"kiss": {"dense_fallback": False}},  # KISS-ICP without its dense fallback
            # KISS-ICP at slam's front-end density (5 points per voxel, 15 cm source sampling)
            "lite": {"kiss": {"max_points_per_voxel": 5, "source_sample": 3.0}}}


def parse_method(spec: str):
    """``"kiss-icp"`` or ``"kiss-icp:nofallback"`` -> ``(method, OdometryConfig)``."""
    from iglnav_geo.odometry import METHODS, OdometryConfig

    method, _, variant = spec.partition(":")
    if method not in METHODS or (variant and variant not in VARIANTS):
        raise ConfigError(f"unknown odometry method '{spec}'", "drift methods",
                          f"one of {', '.join(METHODS)}, optionally ':' and one of {', '.join(VARIANTS)}")
    cfg = OdometryConfig()
    for k, v in VARIANTS.get(variant, {}).items():
        cfg = replace(cfg, **{k: replace(getattr(cfg, k), **v) if isinstance(v, dict) else v})
    cfg.method = method
    return method, validate_config(cfg)


def _yaw_error(A: np.ndarray, B: np.ndarray) -> float:
    """Heading difference (radians) of two camera poses about the world's vertical (z)."""
    fa, fb = A[:3, 2], B[:3, 2]  # optical axes
    d = math.atan2(fa[1], fa[0]) - math.atan2(fb[1], fb[0])
    return abs((d + math.pi) % (2 * math.pi) - math.pi)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle between two vectors (degrees)."""
    return math.degrees(math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b)))


def _errors(est: np.ndarray, gt: np.ndarray, travelled: float) -> dict:
    from iglnav_geo.odometry import ate_rmse

    fe = float(np.linalg.norm(est[-1][:2, 3] - gt[-1][:2, 3]))
    he = math.degrees(_yaw_error(est[-1], gt[-1]))
    # what the occupancy map feels besides the ground-plane drift: the height and the tilt of the camera (the
    # angle between the estimated and the true "up" axes; a tilted camera sees the floor as obstacles)
    up = np.array([0.0, 0.0, 1.0])
    tilt = max(_angle_deg(E[:3, :3].T @ up, G[:3, :3].T @ up) for E, G in zip(est, gt))
    return {"final_error_m": fe, "heading_error_deg": he, "ate_rmse_m": ate_rmse(est, gt),
            "max_height_error_m": float(np.abs(est[:, 2, 3] - gt[:, 2, 3]).max()), "max_tilt_error_deg": tilt,
            "drift_per_m": fe / travelled if travelled > 0 else None,
            "heading_deg_per_m": he / travelled if travelled > 0 else None}


def drift_report(scene: str = "builtin:apartment-0", episodes: int = 3, steps: int = 60, seed: int = 0,
                 noise_multiplier: float = 1.0, methods: tuple = ("kiss-icp",), protocol: str = "nrns",
                 progress: Optional[Callable[[Iterable], Iterable]] = None, min_range: Optional[float] = None,
                 agent: str = "random") -> dict:
    """Drive an agent (seeded) in the simulator with Habitat-style actuation noise and report, per episode and on
    average, the final position and heading error per metre travelled of (a) dead reckoning from the commanded
    actions (no correction) and (b) each odometry method seeded with the commanded motion (correction).

    Drift per metre = |p_est(end) - p_true(end)| / true path length, positions in the ground plane; heading drift
    = |yaw_est(end) - yaw_true(end)| / path length (deg per m); the start pose given to both (as a robot knows where
    it starts in its own frame). ``methods``: odometry methods, ``"METHOD:VARIANT"`` for a row with the
    :data:`VARIANTS` overrides (``kiss-icp:nofallback``: KISS-ICP without ``KissConfig.dense_fallback``;
    ``combined:lite``: a cheaper KISS-ICP), to compare them in one run.
    ``min_range``: KISS-ICP's nearest depth used (m; default 0.2, a real camera's limit; the simulator's depth is
    valid closer, where a robot that bumps into a wall looks). ``agent``: ``random`` or ``explore``.
    """
    from iglnav_geo.odometry.kiss import KissConfig
    from iglnav_geo.sim import ActuationNoise, get_protocol, load_scene

    if episodes < 1 or steps < 2:
        raise ConfigError(f"{episodes} episodes of {steps} steps", "drift report", ">= 1 episode of >= 2 steps")
    if agent not in AGENTS:
        raise ConfigError(f"unknown drift agent '{agent}'", "drift agent", " or ".join(AGENTS))
    specs = {m: parse_method(m) for m in methods}
    for _, cfg in specs.values():
        if min_range is not None:
            cfg.kiss.min_range = float(min_range)
    pr = get_protocol(protocol)
    sc = load_scene(scene)
    noise = ActuationNoise(multiplier=noise_multiplier)
    rng = np.random.default_rng(seed)
    rows = []
    grid = None
    eps = range(episodes) if progress is None else progress(range(episodes))
    for e in eps:
        sim, robot, frames, actions = _drive(sc, pr, noise, seed, e, grid, rng, agent, steps)
        grid = sim.grid
        rows.append(_episode_row(e, sim, robot, frames, actions, pr, specs))
    total = int(sum(r["steps"] + 1 for r in rows))
    return {"scene": scene, "protocol": pr.name, "frames": total, "path_m": float(sum(r["path_m"] for r in rows)),
            "collisions": int(sum(r["collisions"] for r in rows)), "episodes": episodes, "steps": steps, "seed": seed,
            "min_range_m": min_range if min_range is not None else KissConfig().min_range,
            "noise": noise.to_dict(), "agent": agent, "summary": _summary(rows, methods), "per_episode": rows}


def _drive(sc, pr, noise, seed: int, e: int, grid, rng, agent: str, steps: int):
    """Episode ``e``: the agent driven for at most ``steps`` steps from a random navigable start (the simulator
    reuses ``grid`` when given). Returns (simulator, robot, the observed frames, the actions taken)."""
    from iglnav_geo.navigate.agents import EpisodeGoal, Observation, make_agent
    from iglnav_geo.robot.base import SimRobot
    from iglnav_geo.sim import Simulator

    sim = Simulator(sc, pr, noise=noise, seed=seed + 1000 * e, grid=grid)
    start = sim.grid.sample_navigable(rng, component=sim.grid.largest_component(), min_clearance=0.3)
    start3 = np.array([start[0], start[1], 0.0]) if len(start) == 2 else np.asarray(start)
    sim.reset(start3, float(rng.uniform(-math.pi, math.pi)))
    ag = make_agent(agent, pr, seed=seed + e)
    goal = EpisodeGoal(rgb=np.zeros((pr.agent_height_px, pr.agent_width, 3), np.uint8),
                       camera=pr.agent_camera(), protocol=pr, episode_id=f"drift-{e}")
    robot = SimRobot(sim)
    frames, actions = [robot.observe()], []
    ag.reset(goal)
    collided = False
    for k in range(steps):
        a = ag.act(Observation(frame=frames[-1], step=k, collided=collided))
        if a == "stop" or robot.done:
            break
        c0 = sim.collisions
        robot.act(a)
        collided = sim.collisions > c0
        actions.append(a)
        frames.append(robot.observe())
    return sim, robot, frames, actions


def _episode_row(e: int, sim, robot, frames: list, actions: list, pr, specs: dict) -> dict:
    """One episode's row: its path, and the errors of dead reckoning and of each odometry method of ``specs``."""
    from iglnav_geo.odometry import path_length

    gt = robot.ground_truth()
    travelled = path_length(gt)
    row = {"episode": e, "steps": len(actions), "path_m": travelled, "collisions": int(sim.collisions),
           "turns": sum(a != "move_forward" for a in actions)}
    dr = dead_reckoning(actions, pr.forward_step_m, pr.turn_angle, gt[0])
    row["dead_reckoning"] = _errors(np.stack(dr), gt, travelled)
    for m, (method, cfg) in specs.items():
        row[m] = _tracked(method, cfg, frames, actions, pr, gt, travelled)
    return row


def _tracked(method: str, cfg, frames: list, actions: list, pr, gt: np.ndarray, travelled: float) -> dict:
    """The errors, timings and tracking health of one odometry method over the frames, each frame's prior the
    commanded motion, the start pose the true one."""
    from iglnav_geo.odometry import Tracker

    tr = Tracker(method, cfg)
    est, status, sources = [], [], {}
    for k, f in enumerate(frames):
        prior = action_motion(actions[k - 1], pr.forward_step_m, pr.turn_angle) if k else None
        T, h = tr.track(f, prior)
        est.append(gt[0] @ T)
        status.append(h.status)
        sources[h.source] = sources.get(h.source, 0) + 1
    est = np.stack(est) if tr.slam is None else gt[0] @ tr.slam.trajectory()
    cpu = tr.slam.frame_cpu_seconds if tr.slam is not None else tr.cpu_seconds  # slam: integration apart
    out = {**_errors(est, gt, travelled), "seconds_per_frame": tr.seconds / len(frames),
           "cpu_seconds_per_frame_median": float(np.median(cpu)),
           "frames_degraded": status.count("degraded"), "frames_lost": status.count("lost"),
           "pose_sources": sources}
    if tr.slam is not None:
        rep = tr.slam.report()
        out["frames_lost"] = int(rep.get("counts", {}).get("lost", out["frames_lost"]))
        out["frames_relocalized"] = int(rep.get("counts", {}).get("relocalized", 0))
        out["refine_rejected_reasons"] = rep.get("refine_rejected_reasons", {})
        out["refined"] = int(rep.get("counts", {}).get("refined", 0))
    return out


def _summary(rows: list, methods) -> dict:
    """Per dead reckoning and per method: the mean of each error over the episodes, the lost / degraded /
    relocalized frame counts and the timings."""
    summary = {}
    for k in ["dead_reckoning", *methods]:
        s = {}
        for f in ("drift_per_m", "heading_deg_per_m", "ate_rmse_m", "final_error_m", "heading_error_deg",
                  "max_height_error_m", "max_tilt_error_deg"):
            vals = [r[k][f] for r in rows if r[k][f] is not None]
            s[f + "_mean"] = float(np.mean(vals)) if vals else None
        if k != "dead_reckoning":
            for f in ("frames_lost", "frames_degraded", "frames_relocalized"):
                if any(f in r[k] for r in rows):
                    s[f] = int(sum(r[k].get(f, 0) for r in rows))
            s["seconds_per_frame_mean"] = float(np.mean([r[k]["seconds_per_frame"] for r in rows]))
            s["cpu_seconds_per_frame_median"] = float(np.median([r[k]["cpu_seconds_per_frame_median"] for r in rows]))
        summary[k] = s
    return summary

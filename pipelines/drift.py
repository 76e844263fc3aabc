"""The drift experiment: how far dead reckoning (commanded steps) and odometry drift per metre travelled under
actuation noise in the simulator (a composition of the simulator, a random agent, the robot loop's dead reckoning
and the odometry trackers)."""
from __future__ import annotations

import math
from typing import Callable, Iterable, Optional

import numpy as np

from iglnav_geo.errors import ConfigError
from iglnav_geo.robot.loop import action_motion, dead_reckoning


def drift_report(scene: str = "builtin:apartment-0", episodes: int = 3, steps: int = 60, seed: int = 0,
                 noise_multiplier: float = 1.0, methods: tuple = ("kiss-icp",), protocol: str = "nrns",
                 progress: Optional[Callable[[Iterable], Iterable]] = None, min_range: Optional[float] = None) -> dict:
    """Drive a random agent (seeded) in the simulator with Habitat-style actuation noise and report, per episode and
    on average, the final position error per metre travelled of (a) dead reckoning from the commanded actions (no
    correction) and (b) each odometry method seeded with the commanded motion (correction).

    Drift per metre = |p_est(end) - p_true(end)| / true path length, positions in the ground plane, the start
    pose given to both (as a robot knows where it starts in its own frame). ``min_range``: KISS-ICP's nearest
    depth used (m; default 0.2, a real camera's limit; the simulator's depth is valid closer, where a robot that
    bumps into a wall looks).
    """
    from iglnav_geo.navigate.agents import EpisodeGoal, Observation, make_agent
    from iglnav_geo.odometry import OdometryConfig, Tracker, ate_rmse, path_length
    from iglnav_geo.robot.base import SimRobot
    from iglnav_geo.sim import ActuationNoise, Simulator, get_protocol, load_scene

    if episodes < 1 or steps < 2:
        raise ConfigError(f"{episodes} episodes of {steps} steps", "drift report", ">= 1 episode of >= 2 steps")
    pr = get_protocol(protocol)
    sc = load_scene(scene)
    noise = ActuationNoise(multiplier=noise_multiplier)
    rng = np.random.default_rng(seed)
    rows = []
    grid = None
    eps = range(episodes) if progress is None else progress(range(episodes))
    for e in eps:
        sim = Simulator(sc, pr, noise=noise, seed=seed + 1000 * e, grid=grid)
        grid = sim.grid
        start = sim.grid.sample_navigable(rng, component=sim.grid.largest_component(), min_clearance=0.3)
        start3 = np.array([start[0], start[1], 0.0]) if len(start) == 2 else np.asarray(start)
        sim.reset(start3, float(rng.uniform(-math.pi, math.pi)))
        agent = make_agent("random", pr, seed=seed + e)
        goal = EpisodeGoal(rgb=np.zeros((pr.agent_height_px, pr.agent_width, 3), np.uint8),
                           camera=pr.agent_camera(), protocol=pr, episode_id=f"drift-{e}")
        robot = SimRobot(sim)
        frames, actions = [robot.observe()], []
        agent.reset(goal)
        for k in range(steps):
            a = agent.act(Observation(frame=frames[-1], step=k))
            if a == "stop" or robot.done:
                break
            robot.act(a)
            actions.append(a)
            frames.append(robot.observe())
        gt = robot.ground_truth()
        travelled = path_length(gt)
        row = {"episode": e, "steps": len(actions), "path_m": travelled,
               "collisions": int(sim.collisions)}
        dr = dead_reckoning(actions, pr.forward_step_m, pr.turn_angle, gt[0])
        row["dead_reckoning"] = {"final_error_m": float(np.linalg.norm(dr[-1][:2, 3] - gt[-1][:2, 3])),
                                 "ate_rmse_m": ate_rmse(dr, gt)}
        for m in methods:
            cfg = OdometryConfig()
            if min_range is not None:
                cfg.kiss.min_range = float(min_range)
            tr = Tracker(m, cfg)
            est, status = [], []
            for k, f in enumerate(frames):
                prior = action_motion(actions[k - 1], pr.forward_step_m, pr.turn_angle) if k else None
                T, h = tr.track(f, prior)
                est.append(gt[0] @ T)
                status.append(h.status)
            est = np.stack(est) if tr.slam is None else gt[0] @ tr.slam.trajectory()
            row[m] = {"final_error_m": float(np.linalg.norm(est[-1][:2, 3] - gt[-1][:2, 3])),
                      "ate_rmse_m": ate_rmse(est, gt), "seconds_per_frame": tr.seconds / len(frames),
                      "frames_degraded": status.count("degraded"), "frames_lost": status.count("lost")}
        for k in ["dead_reckoning", *methods]:
            row[k]["drift_per_m"] = row[k]["final_error_m"] / travelled if travelled > 0 else None
        rows.append(row)
    summary = {}
    for k in ["dead_reckoning", *methods]:
        vals = [r[k]["drift_per_m"] for r in rows if r[k]["drift_per_m"] is not None]
        summary[k] = {"drift_per_m_mean": float(np.mean(vals)) if vals else None,
                      "ate_rmse_m_mean": float(np.mean([r[k]["ate_rmse_m"] for r in rows]))}
        if k != "dead_reckoning":
            summary[k]["frames_lost"] = int(sum(r[k]["frames_lost"] for r in rows))
            summary[k]["frames_degraded"] = int(sum(r[k]["frames_degraded"] for r in rows))
    total = int(sum(r["steps"] + 1 for r in rows))
    return {"scene": scene, "protocol": pr.name, "frames": total,
            "collisions": int(sum(r["collisions"] for r in rows)), "episodes": episodes, "steps": steps, "seed": seed,
            "min_range_m": min_range if min_range is not None else OdometryConfig().kiss.min_range,
            "noise": noise.to_dict(), "agent": "random", "summary": summary, "per_episode": rows}

"""The robot loop: any agent behind the simulator's Agent interface drives any Robot; odometry gives the poses a
real robot lacks. And the simulator's drift report: how far dead reckoning (commanded steps) and odometry drift
per metre travelled under actuation noise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional

import numpy as np

from iglnav_geo.errors import ConfigError
from iglnav_geo.geometry.se3 import make_pose, so3_exp


def action_motion(action: str, forward_m: float, turn_rad: float) -> np.ndarray:
    """The nominal camera motion ``T_prev_cur`` of a discrete action (OpenCV camera: forward +z, yaw about -y)."""
    if action == "move_forward":
        return make_pose(np.eye(3), [0.0, 0.0, forward_m])
    if action in ("turn_left", "turn_right"):
        a = turn_rad if action == "turn_left" else -turn_rad
        return make_pose(so3_exp([0.0, -a, 0.0]), np.zeros(3))  # left = counter-clockwise seen from above
    return np.eye(4)


def open_source(spec: str, **opts):
    """A Robot from a source spec: a dataset folder (replay), a ROS bag (``.bag`` / ROS 2 folder / ``.db3`` /
    ``.mcap``), or ``realsense``. ``opts``: topic names (``color_topic``, ``depth_topic``, ``info_topic``),
    ``max_dt``, ``frames`` (a slice for datasets), ``max_frames`` (RealSense)."""
    from iglnav_geo.robot.base import ReplayRobot, SourceRobot

    if spec == "realsense":
        from iglnav_geo.robot.realsense import RealSenseSource

        return SourceRobot(RealSenseSource(max_frames=opts.get("max_frames")))
    from iglnav_geo.robot.bag import BagSource, is_bag

    if is_bag(spec):
        keys = ("color_topic", "depth_topic", "info_topic", "max_dt", "depth_scale")
        return SourceRobot(BagSource(spec, **{k: opts[k] for k in keys if opts.get(k) is not None}))
    from iglnav_geo.data import open_dataset

    ds = open_dataset(spec)
    return ReplayRobot(ds[opts.get("frames") or slice(None)])


@dataclass
class RobotRun:
    actions: list = field(default_factory=list)
    poses: list = field(default_factory=list)         # estimated T_world_cam per observed frame
    timestamps: list = field(default_factory=list)
    health: list = field(default_factory=list)
    steps: int = 0
    stopped: bool = False
    odometry_seconds: float = 0.0

    def summary(self) -> dict:
        from collections import Counter

        st = Counter(h.status for h in self.health)
        return {"steps": self.steps, "frames": len(self.poses), "stopped": self.stopped,
                "actions": dict(Counter(self.actions)),
                "tracking": {"ok": st.get("ok", 0), "degraded": st.get("degraded", 0), "lost": st.get("lost", 0)},
                "odometry_seconds_per_frame": self.odometry_seconds / max(len(self.poses), 1)}


def run_robot(robot, agent, goal, max_steps: int = 500, odometry: Optional[str] = "kiss-icp", odometry_config=None,
              motion: Optional[tuple] = None, progress: Optional[Callable[[Iterable], Iterable]] = None) -> RobotRun:
    """Run ``agent`` on ``robot`` until it stops, the robot has no more frames, or ``max_steps``.

    Each step: observe -> odometry (the frame gets the estimated ``T_world_cam``) -> ``agent.act`` -> ``robot.act``.
    ``motion``: ``(forward_m, turn_rad)`` of the actions, used as the odometry's motion prior (None: constant
    velocity). ``odometry=None``: frames keep whatever pose the robot gives (None for real robots).
    """
    from iglnav_geo.navigate.agents import Observation

    tracker = None
    if odometry is not None:
        from iglnav_geo.odometry import Tracker

        tracker = Tracker(odometry, odometry_config)
    agent.reset(goal)
    run = RobotRun()
    prior = None
    steps = range(max_steps) if progress is None else progress(range(max_steps))
    for step in steps:
        frame = robot.observe()
        if tracker is not None:
            T, h = tracker.track(frame, prior)
            frame.T_world_cam = T
            run.health.append(h)
        run.poses.append(None if frame.T_world_cam is None else np.array(frame.T_world_cam))
        run.timestamps.append(float(frame.timestamp))
        if robot.done:  # the last frame (a replay or bag has ended, the simulator's step budget is spent)
            break
        action = agent.act(Observation(frame=frame, step=step))
        run.actions.append(action)
        run.steps += 1
        robot.act(action)
        if action == "stop":
            run.stopped = True
            break
        prior = action_motion(action, *motion) if motion is not None else None
    if tracker is not None:
        run.odometry_seconds = tracker.seconds
        if tracker.slam is not None and len(run.poses):  # poses after the last loop-closure optimisation
            run.poses = list(tracker.slam.trajectory())
    return run


def _dead_reckoning(actions, forward_m: float, turn_rad: float, T0: np.ndarray) -> np.ndarray:
    T = [np.array(T0)]
    for a in actions:
        T.append(T[-1] @ action_motion(a, forward_m, turn_rad))
    return np.stack(T)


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
    from iglnav_geo.navigate.agents import EpisodeGoal, make_agent
    from iglnav_geo.odometry import OdometryConfig, ate_rmse, path_length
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
        from iglnav_geo.navigate.agents import Observation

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
        dr = _dead_reckoning(actions, pr.forward_step_m, pr.turn_angle, gt[0])
        row["dead_reckoning"] = {"final_error_m": float(np.linalg.norm(dr[-1][:2, 3] - gt[-1][:2, 3])),
                                 "ate_rmse_m": ate_rmse(dr, gt)}
        for m in methods:
            from iglnav_geo.odometry import Tracker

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

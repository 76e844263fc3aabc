"""The robot loop: any agent behind the simulator's Agent interface drives any Robot; odometry gives the poses a
real robot lacks; dead reckoning from the commanded actions. (The drift experiment that compares the two in the
simulator is a composition: :mod:`iglnav_geo.pipelines.drift`.)
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional

import numpy as np

from iglnav_geo.errors import ConfigError, Hint
from iglnav_geo.navigate.actions import action_motion  # noqa: F401  (one definition; robot.loop.action_motion kept)


def open_source(spec: str, **opts):
    """A Robot from a source spec: a dataset folder (replay), a ROS bag (``.bag`` / ROS 2 folder / ``.db3`` /
    ``.mcap``), or ``realsense``. ``opts``: topic names (``color_topic``, ``depth_topic``, ``info_topic``),
    ``max_dt``, ``frames`` (a slice for datasets), ``max_frames`` (RealSense), ``keep_poses`` (a replay hands its
    recorded poses to the agent; default: they only score the run)."""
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
    sel = opts.get("frames") or slice(None)
    view = ds[sel]
    if len(view) == 0:
        text = ":".join("" if v is None else str(v) for v in (sel.start, sel.stop, sel.step))
        raise ConfigError(f"frame range '{text}' selects no frames of the replay", "frames",
                          f"positions 0..{len(ds) - 1} of its {len(ds)} frames", hint=Hint("frames"))
    return ReplayRobot(view, keep_poses=bool(opts.get("keep_poses")))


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
    ``progress`` wraps the loop's range: ``max_steps`` long, or the frames left when the robot knows them
    (``robot.frames_left``: a replay), so a progress bar's total is what can run.
    """
    from iglnav_geo.navigate.agents import Observation

    tracker = None
    if odometry is not None:
        from iglnav_geo.odometry import Tracker

        tracker = Tracker(odometry, odometry_config)
    agent.reset(goal)
    run = RobotRun()
    prior = None
    left = getattr(robot, "frames_left", None)
    n = max_steps if left is None else max(1, min(max_steps, int(left)))
    steps = range(n) if progress is None else progress(range(n))
    for step in steps:
        frame = robot.observe()
        if tracker is not None:
            T, h = tracker.track(frame, prior)
            frame.T_world_cam = T
            run.health.append(h)
        run.poses.append(None if frame.T_world_cam is None else np.array(frame.T_world_cam))
        run.timestamps.append(float(frame.timestamp))
        if robot.done:  # the last frame (a replay or bag has ended, the simulator's step budget is spent)
            if step == n - 1:
                continue  # the range's last item: the loop ends as a progress bar expects (n of n)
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


def dead_reckoning(actions, forward_m: float, turn_rad: float, T0: np.ndarray) -> np.ndarray:
    """``(len(actions) + 1, 4, 4)`` poses from ``T0`` by the nominal motion of each commanded action (no correction:
    what actuation noise and collisions do to the true motion is not seen)."""
    T = [np.array(T0)]
    for a in actions:
        T.append(T[-1] @ action_motion(a, forward_m, turn_rad))
    return np.stack(T)

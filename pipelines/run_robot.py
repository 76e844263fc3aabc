"""``iglnav run-robot``'s job: an agent drives a robot source (a recorded replay, a ROS bag, a RealSense or the
simulator), odometry estimating the poses the robot does not have; with a goal photo, where the goal camera is.

    >>> job = RobotJob(source="../shared/data/7scenes-redkitchen", out="runs/robot", agent="igl", goal=goal_image)
    >>> res = run(job)          # res["summary"] is run.json's summary; files: trajectory.txt, run.json,
    ...                         # goal_pose.json and goal.png (with a goal photo)

Frames: odometry's world is the first camera's frame at the first frame (OpenCV axes: x right, y down, z forward,
metres). The agent's map estimates gravity from the surface normals it sees (floor, table tops: see
:func:`iglnav_geo.gaussians.embedding.estimate_alignment`); ``goal_pose.json`` gives the goal both in the odometry
frame and rotated into that gravity-aligned frame (z up, origin at the first camera). A replay that records poses
also gets the goal in the recording's own world (aligned at the first replayed frame), for scoring.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from iglnav_geo.errors import ConfigError

GOAL_AGENTS = ("igl", "match-only")      # agents that look for a goal photo (they need one)
GRAVITY_MIN_FRACTION = 0.05  # estimate_alignment falls back to the camera's down axis below this fraction
ODOMETRY_FRAME = "the odometry frame (the first camera at the first frame: x right, y down, z forward)"
ALIGNED_FRAME = ("gravity-aligned: z up, origin at the first camera, x along the first camera's x axis (right) on the "
                 "ground (metres)")


@dataclass
class RobotJob:
    """What ``iglnav run-robot`` was asked (option names as on the command line, in snake_case)."""
    source: str
    out: str
    agent: str = "random"
    steps: int = 100
    odometry: str = "auto"
    seed: int = 0
    frames: Optional[str] = None                # START:STOP:STEP, replays only
    topics: dict = field(default_factory=dict)  # color_topic, depth_topic, info_topic, max_dt (bags)
    goal: object = None                         # a GoalImage, or None
    goal_photo: Optional[str] = None            # the goal photo's path (for the summary)
    agent_options: dict = field(default_factory=dict)

    @property
    def replay(self) -> bool:
        return not self.source.startswith("sim:")

    @property
    def live(self) -> bool:
        """A source whose frames carry no pose at all (a bag, a RealSense)."""
        if self.source == "realsense":
            return True
        from iglnav_geo.robot.bag import is_bag

        return is_bag(self.source)

    def validate(self) -> "RobotJob":
        from iglnav_geo.navigate.agents import agent_names
        from iglnav_geo.odometry import METHODS

        if self.steps < 1:
            raise ConfigError(f"{self.steps} steps", "--steps", "a positive number")
        if self.odometry not in ("none", "auto") and self.odometry not in METHODS:
            raise ConfigError(f"unknown odometry '{self.odometry}'", "--odometry",
                              " or ".join((*METHODS, "auto", "none")))
        if self.agent not in agent_names():
            raise ConfigError(f"unknown agent '{self.agent}'", "--agent", f"one of {', '.join(agent_names())}")
        if self.goal is not None and self.agent not in GOAL_AGENTS:
            raise ConfigError(f"agent '{self.agent}' does not look for a goal photo", "--agent",
                              " or ".join(GOAL_AGENTS))
        if self.goal is None and self.agent in GOAL_AGENTS:
            raise ConfigError(f"agent '{self.agent}' looks for a goal photo and none was given", "--goal-photo",
                              "--goal-photo IMG (with --goal-camera CAM or --goal-hfov DEG)")
        if self.odometry == "none" and self.live:
            raise ConfigError(f"'{self.source}' gives no poses, so odometry cannot be off", "--odometry none",
                              "--odometry auto (slam) or another method")
        return self

    @property
    def method(self) -> Optional[str]:
        """The odometry method run (None: the source's own poses reach the agent)."""
        if self.odometry == "auto":
            return "slam"
        return None if self.odometry == "none" else self.odometry


def _agent(job: RobotJob, protocol):
    from iglnav_geo.navigate.agents import make_agent

    # a hand-held replay has no floor height and may roll
    options = {"goal_height_range_m": None, "max_roll_deg": None} if job.agent == "igl" and job.replay else {}
    options.update(job.agent_options)
    ag = make_agent(job.agent, protocol, seed=job.seed, **options)
    if getattr(ag, "privileged", False):
        raise ConfigError(f"agent '{job.agent}' is privileged (it needs an episode's goal from the simulator)",
                          "--agent", "a non-privileged agent (random) for run-robot; run privileged agents with "
                                     "iglnav navigate")
    return ag


def _robot(job: RobotJob, protocol):
    """(robot, motion prior of the actions or None)."""
    keep = job.method is None  # --odometry none: the source's own poses reach the agent
    if job.source.startswith("sim:"):
        from iglnav_geo.robot.base import SimRobot
        from iglnav_geo.sim import ActuationNoise, Simulator, load_scene

        sim = Simulator(load_scene(job.source[4:]), protocol, noise=ActuationNoise(), seed=job.seed)
        rng = np.random.default_rng(job.seed)
        start = sim.grid.sample_navigable(rng, component=sim.grid.largest_component(), min_clearance=0.3)
        sim.reset(np.array([start[0], start[1], 0.0]), float(rng.uniform(-np.pi, np.pi)))
        return SimRobot(sim, keep_poses=keep), (protocol.forward_step_m, protocol.turn_angle)
    from iglnav_geo.data.selection import parse_slice
    from iglnav_geo.robot.loop import open_source

    robot = open_source(job.source, frames=parse_slice(job.frames, "--frames"), keep_poses=keep, **job.topics)
    if keep and robot.observe().T_world_cam is None:
        robot.close()
        raise ConfigError(f"'{job.source}' records no poses, so odometry cannot be off", "--odometry none",
                          "--odometry auto (slam) or another method")
    return robot, None


def run(job: RobotJob, progress: Optional[Callable] = None) -> dict:
    """Run the job; write OUT/trajectory.txt, run.json, and with a goal photo goal_pose.json and goal.png.
    Returns ``{"summary": run.json's summary, "goal_pose": goal_pose.json or None, "files": [paths written]}``."""
    from iglnav_geo.io_utils import atomic_write_json
    from iglnav_geo.navigate.agents import EpisodeGoal
    from iglnav_geo.robot.loop import run_robot
    from iglnav_geo.sim import get_protocol

    job.validate()
    pr = get_protocol("nrns")
    ag = _agent(job, pr)
    robot, motion = _robot(job, pr)
    gt = None
    final = None
    try:
        first = robot.observe()
        g = job.goal
        if g is not None:
            goal = EpisodeGoal(rgb=g.rgb, camera=g.camera, protocol=pr, episode_id=g.name, depth=g.depth,
                               hfov_hint=g.hfov_hint)
        else:  # an agent that does not look for a goal (random, explore)
            goal = EpisodeGoal(rgb=first.rgb, camera=first.camera, protocol=pr, episode_id="run-robot")
        run_ = run_robot(robot, ag, goal, max_steps=job.steps, odometry=job.method, motion=motion,
                         progress=progress)
        if g is not None and hasattr(ag, "refine_goal"):
            final = ag.refine_goal()  # the fine stage on the whole map, from the estimate found on the way
        if hasattr(robot, "ground_truth"):
            gt = robot.ground_truth()
    finally:
        robot.close()
    outdir = Path(job.out)
    summary = {"source": job.source, "agent": job.agent, "odometry": job.odometry if job.method is None else
               job.method, **run_.summary(), "out": str(outdir), "ate_rmse_m": None}
    files, pose = [], None
    have = [p for p in run_.poses if p is not None]
    if len(have) == len(run_.poses) and have:
        from iglnav_geo.data import write_tum_trajectory

        P = np.stack(have)
        write_tum_trajectory(outdir / "trajectory.txt", run_.timestamps, P)
        files.append(outdir / "trajectory.txt")
        if gt is not None and job.method is not None and len(gt) >= len(P) and len(P) >= 2:
            from iglnav_geo.odometry import ate_rmse

            summary["ate_rmse_m"] = ate_rmse(P, gt[:len(P)])
    if g is not None:
        summary["goal"] = {"photo": job.goal_photo, **goal_summary(ag, run_, final)}
        pose = goal_pose(ag, run_, summary["goal"], gt if job.replay else None, job)
        summary["goal"]["frame"] = pose["frame"]
        if pose.get("ground_truth_world"):
            summary["goal"]["T_world_cam_ground_truth_world"] = pose["ground_truth_world"]["T_world_cam"]
        atomic_write_json(outdir / "goal_pose.json", pose)
        files.append(outdir / "goal_pose.json")
        pic = goal_picture(outdir / "goal.png", ag, run_, pose, job)
        if pic is not None:
            files.append(pic)
        summary["goal"]["files"] = [str(p) for p in files[-2:] if p.name.startswith("goal")]
    atomic_write_json(outdir / "run.json", {"summary": summary, "actions": run_.actions,
                                            "health": [h.to_dict() for h in run_.health]})
    files.append(outdir / "run.json")
    return {"summary": summary, "goal_pose": pose, "files": [str(p) for p in files]}


def goal_summary(agent, run, final: Optional[dict] = None) -> dict:
    """What a goal-photo run found: when the stopper fired (and how often it was asked), the goal pose, the step
    and the stage that found it, and the final fine pass on the whole map."""
    rep = agent.report() if hasattr(agent, "report") else {}
    decisions = rep.get("stopper_decisions", [])
    fires = [d["step"] for d in decisions if d.get("fire")]
    return {"stopper_first_fired_step": fires[0] if fires else None, "stopper_fired_steps": fires[:100],
            "stopper_checks": len(decisions),
            "T_world_cam": rep.get("goal_T_world_cam"), "found_step": rep.get("goal_step"),
            "source": rep.get("goal_source"), "fine": rep.get("fine", [])[:20], "stopped": run.stopped,
            "final_fine": None if final is None else {k: final.get(k) for k in
                                                      ("status", "reason", "confidence", "shift_m", "kept")}}


def _gravity(agent) -> tuple:
    """(T_aligned_world 4x4, how gravity is known) from the agent's map; (None, why not) without one."""
    gmap = getattr(agent, "map", None)
    T = getattr(gmap, "T_align", None)
    if T is None:
        return None, "unknown: the agent keeps no map"
    info = getattr(gmap, "align_info", None) or {}
    frac = info.get("horizontal_normal_fraction", 0.0)
    if info.get("method") == "auto" and "angle_to_world_down_deg" in info and frac >= GRAVITY_MIN_FRACTION:
        how = (f"estimated from the surface normals of the map's first frame (floor, table tops; "
               f"{100 * frac:.0f}% of its normals); it is {info['angle_to_world_down_deg']:.1f} deg from the "
               "frame's -z")
    elif info.get("method") == "auto":
        how = (f"not estimated: too few floor or table normals in the map's first frame ({100 * frac:.0f}% of its "
               f"normals, {100 * GRAVITY_MIN_FRACTION:.0f}% needed); the first camera's down axis (+y) is taken as "
               "gravity, so the aligned pose is only as upright as that camera was held")
    else:
        how = "the map's world is taken as z-up (no estimate)"
    return np.asarray(T, np.float64), how


def _describe(T: np.ndarray) -> dict:
    T = np.asarray(T, np.float64)
    fwd = T[:3, 2]
    return {"T_world_cam": T.tolist(), "position_m": T[:3, 3].tolist(),
            "heading_deg": math.degrees(math.atan2(fwd[1], fwd[0])),
            "pitch_deg": math.degrees(math.asin(float(np.clip(fwd[2], -1, 1))))}


def goal_pose(agent, run, g: dict, gt: Optional[np.ndarray], job: RobotJob) -> dict:
    """``goal_pose.json``: the goal camera (camera-to-world, OpenCV camera axes) in the frame the run's poses are
    in, gravity-aligned where the map knows gravity, and in the recording's world where it records poses."""
    own = job.method is None
    frame = ("the source's own world (that of the replay's recorded poses, or the simulator's)" if own
             else ODOMETRY_FRAME)
    out = {"goal_photo": job.goal_photo, "localized": g["T_world_cam"] is not None, "found_step": g["found_step"],
           "source": g["source"], "frame": frame, "camera_axes": "OpenCV: x right, y down, z forward",
           "T_world_cam": g["T_world_cam"], "gravity_aligned": None, "ground_truth_world": None}
    if g["T_world_cam"] is None:
        return out
    Tg = np.asarray(g["T_world_cam"], np.float64)
    T_al, how = _gravity(agent)
    if T_al is not None:
        out["gravity_aligned"] = {"frame": ALIGNED_FRAME if not own else "the source's world rotated to z up",
                                  "gravity": how, "T_aligned_world": T_al.tolist(), **_describe(T_al @ Tg)}
    else:
        out["gravity_aligned"] = {"gravity": how}
    if gt is not None and len(gt) and run.poses and run.poses[0] is not None and not own:
        # the same goal pose in the recording's world, aligned at the first replayed frame (for scoring)
        T = np.asarray(gt[0]) @ np.linalg.inv(np.asarray(run.poses[0])) @ Tg
        out["ground_truth_world"] = {"frame": "the recording's world, aligned at the first replayed frame",
                                     **_describe(T)}
    return out


def _goal_camera(agent, job: RobotJob):
    from iglnav_geo.geometry.camera import Camera

    g = job.goal
    cam = getattr(getattr(agent, "goal", None), "camera", None) or g.camera
    if cam is None and g.hfov_hint is not None:
        h, w = g.rgb.shape[:2]
        cam = Camera.from_hfov(w, h, g.hfov_hint)
    return cam


def _render_at(agent, cam, T) -> Optional[np.ndarray]:
    gmap = getattr(agent, "map", None)
    if gmap is None or not len(gmap) or cam is None:
        return None
    import torch

    from iglnav_geo.render import rasterize

    with torch.no_grad():
        rgb, _, _, _ = rasterize(gmap.gaussians().to_torch(), cam, torch.as_tensor(T, dtype=torch.float32))
    return (rgb.clamp(0, 1).numpy() * 255.0 + 0.5).astype(np.uint8)


def _header(img: np.ndarray, lines: list) -> np.ndarray:
    """``img`` under a white strip holding ``lines`` of text."""
    import cv2

    strip = np.full((8 + 18 * len(lines), img.shape[1], 3), 255, np.uint8)
    for k, text in enumerate(lines):
        cv2.putText(strip, text, (6, 18 + 18 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([strip, np.ascontiguousarray(img)], 0)


def _topdown(agent, run, pose: dict, T_al: np.ndarray, side_px: int = 600) -> np.ndarray:
    """The map from above (gravity-aligned), the path (orange, start green) and the goal camera (red, an arrow
    along its view), with a 1 m bar; RGB."""
    import cv2

    from iglnav_geo.gaussians.types import sh0_to_rgb
    from iglnav_geo.pipelines.plots import topdown_image

    R, t = T_al[:3, :3], T_al[:3, 3]
    path = np.array([R @ p[:3, 3] + t for p in run.poses if p is not None]).reshape(-1, 3)
    ga = pose.get("gravity_aligned") or {}
    Tg = np.asarray(ga["T_world_cam"]) if "T_world_cam" in ga else None
    marks = np.concatenate([path, Tg[None, :3, 3]]) if Tg is not None else path
    gmap = getattr(agent, "map", None)
    means, rgb = np.zeros((0, 3)), np.zeros((0, 3))
    if gmap is not None and len(gmap):
        gs = gmap.gaussians().numpy()
        keep = np.asarray(gs.opacities).reshape(-1) >= 0.3
        means, rgb = np.asarray(gs.means)[keep] @ R.T + t, np.asarray(sh0_to_rgb(gs.sh[keep, 0]))
    xy = np.concatenate([np.percentile(means[:, :2], [0.5, 99.5], axis=0) if len(means) else marks[:1, :2],
                         marks[:, :2]])
    lo, hi = xy.min(0) - 0.3, xy.max(0) + 0.3          # the map and every mark, with a margin
    px = float(max((hi - lo).max() / side_px, 0.002))
    img, geo = topdown_image(means if len(means) else marks, rgb if len(means) else np.full((len(marks), 3), 1.0),
                             px_m=px, radius_px=max(1, int(round(0.01 / px))))
    w, h = (np.ceil((hi - lo) / px).astype(int) + 1).tolist()
    canvas = np.full((h, w, 3), 255, np.uint8)      # the top view placed on the canvas spanning map and marks
    c0, r0 = int(round((geo["origin_xy"][0] - lo[0]) / px)), int(round((hi[1] - geo["origin_xy"][1]) / px))
    ih, iw = img.shape[:2]
    rs, cs = slice(max(r0, 0), min(r0 + ih, h)), slice(max(c0, 0), min(c0 + iw, w))
    canvas[rs, cs] = img[rs.start - r0:rs.stop - r0, cs.start - c0:cs.stop - c0]
    bgr = np.ascontiguousarray(canvas[..., ::-1])

    def pix(p):
        return int(round((p[0] - lo[0]) / px)), int(round((hi[1] - p[1]) / px))

    if len(path) >= 2:
        cv2.polylines(bgr, [np.array([pix(p) for p in path], np.int32).reshape(-1, 1, 2)], False, (20, 140, 245),
                      2, cv2.LINE_AA)
    if len(path):
        cv2.circle(bgr, pix(path[0]), 6, (60, 160, 60), -1, cv2.LINE_AA)
    if Tg is not None:
        f = Tg[:3, 2]
        a, b = pix(Tg[:3, 3]), pix(Tg[:3, 3] + 0.4 * f / max(np.linalg.norm(f[:2]), 1e-6))
        cv2.arrowedLine(bgr, a, b, (40, 40, 220), 2, cv2.LINE_AA, tipLength=0.3)
        cv2.circle(bgr, a, 6, (40, 40, 220), -1, cv2.LINE_AA)
    bar = int(round(1.0 / px))
    if 8 < bar < w - 20:
        cv2.line(bgr, (10, h - 12), (10 + bar, h - 12), (0, 0, 0), 3)
        cv2.putText(bgr, "1 m", (10, h - 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return bgr[..., ::-1]


def goal_picture(path: Path, agent, run, pose: dict, job: RobotJob) -> Optional[Path]:
    """``goal.png``: left, the map from above (z up) with the path and the goal camera; right, the goal photo
    above the map's render at the goal estimate. None when there is nothing to draw (no pose at all)."""
    import cv2

    from iglnav_geo.data.images import write_color

    if not any(p is not None for p in run.poses):
        return None
    T_al, _ = _gravity(agent)
    top = _topdown(agent, run, pose, np.eye(4) if T_al is None else T_al)
    ga = pose.get("gravity_aligned") or {}
    if pose["T_world_cam"] is None:
        where = "goal not localized"
    elif "position_m" in ga:
        where = "goal camera at ({:.2f}, {:.2f}, {:.2f}) m, heading {:.0f} deg (gravity-aligned frame)".format(
            *ga["position_m"], ga["heading_deg"])
    else:
        where = "goal camera at ({:.2f}, {:.2f}, {:.2f}) m ({})".format(*np.asarray(pose["T_world_cam"])[:3, 3],
                                                                      pose["frame"])
    top = _header(top, ["the map from above" + (", z up" if T_al is not None else "") + f", {len(run.poses)} "
                        "frames: path orange (start green), goal camera red", where])
    photo = job.goal.rgb
    render = None
    if pose["T_world_cam"] is not None:
        render = _render_at(agent, _goal_camera(agent, job), np.asarray(pose["T_world_cam"]))
    w = 480

    def fit(img):
        return cv2.resize(img, (w, int(round(img.shape[0] * w / img.shape[1]))), interpolation=cv2.INTER_AREA)

    col = [_header(fit(photo), [f"goal photo {Path(job.goal_photo).name if job.goal_photo else ''}"])]
    col.append(_header(fit(render), ["the map rendered at the goal estimate"]) if render is not None else
               _header(np.full_like(fit(photo), 255), ["no render: the goal was not localized"]))
    col = np.concatenate(col, 0)
    h = max(top.shape[0], col.shape[0])

    def pad(img):
        return np.pad(img, ((0, h - img.shape[0]), (0, 0), (0, 0)), constant_values=255)

    write_color(path, np.concatenate([pad(top), np.full((h, 8, 3), 255, np.uint8), pad(col)], 1))
    return path

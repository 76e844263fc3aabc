"""``iglnav run-robot SOURCE``: an agent drives a robot (recorded replay, ROS bag, RealSense, or the simulator),
odometry tracking its poses; ``iglnav odometry-drift SCENE``: drift per metre in the simulator, with and without
odometry correcting the actuation noise."""
from __future__ import annotations

from typing import Optional

import typer

from iglnav_geo.cli.app import app


@app.command("run-robot")
def run_robot_cmd(
    source: str = typer.Argument(..., help="dataset folder (replay) | ROS bag (.bag, ROS 2 folder, .db3, .mcap) | "
                                           "realsense | sim:SCENE (e.g. sim:builtin:apartment-0)"),
    out: str = typer.Option(..., "--out", "-o", help="output folder: trajectory.txt (TUM), run.json"),
    agent: str = typer.Option("random", "--agent",
                              help="a non-privileged agent: random (privileged agents such as the oracle need an "
                                   "episode's goal: run them with iglnav navigate)"),
    steps: int = typer.Option(100, "--steps", help="at most this many actions"),
    odometry: str = typer.Option("auto", "--odometry",
                                 help="auto (slam when the source gives no poses, else its poses) | slam | "
                                      "kiss-icp | open3d | combined | none"),
    seed: int = typer.Option(0, "--seed", help="agent / simulator seed"),
    frames: Optional[str] = typer.Option(None, "--frames", help="START:STOP:STEP (dataset replay only)"),
    color_topic: Optional[str] = typer.Option(None, "--color-topic", help="bag colour topic"),
    depth_topic: Optional[str] = typer.Option(None, "--depth-topic", help="bag depth topic (registered to colour)"),
    info_topic: Optional[str] = typer.Option(None, "--info-topic", help="bag camera_info topic"),
    max_dt: Optional[float] = typer.Option(None, "--max-dt", help="colour/depth sync tolerance (s), default 0.02"),
    goal_photo: Optional[str] = typer.Option(None, "--goal-photo", help="the goal photo (PNG/JPEG) the agent "
                                                                       "looks for (igl, match-only)"),
    goal_camera: Optional[str] = typer.Option(None, "--goal-camera", help='goal photo intrinsics JSON {"width", '
                                                                          '"height", "fx", "fy", "cx", "cy"}'),
    goal_hfov: Optional[float] = typer.Option(None, "--goal-hfov", help="goal horizontal FOV in degrees when the "
                                                                        "intrinsics are unknown"),
    goal_depth: Optional[str] = typer.Option(None, "--goal-depth", help="goal depth: 16-bit PNG in mm or float32 "
                                                                        ".npy in metres"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
    config_file: Optional[str] = typer.Option(None, "--config", help="agent config file, YAML or JSON (igl: "
                                              "IglConfig fields; others: their options)"),
) -> None:
    """Run an agent on a robot; odometry estimates the poses the robot does not have.

    A replay or a bag does not react to the actions (they are logged); the simulator does. With --goal-photo
    the agent looks for that photo; run.json says when the stopper fired and which goal pose was found.

    Example: iglnav run-robot ../shared/data/7scenes-redkitchen --frames 0:50 --agent random --out runs/robot

    Example: iglnav run-robot ../shared/data/7scenes-redkitchen --agent igl --goal-photo goal.png
    --goal-camera cam.json --out runs/robot-goal
    """
    from pathlib import Path

    import numpy as np

    from iglnav_geo.cli.common import check_out_dir, echo, parse_slice, print_json, progress, set_quiet

    set_quiet(quiet)
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.io_utils import atomic_write_json
    from iglnav_geo.navigate.agents import EpisodeGoal, make_agent
    from iglnav_geo.odometry import METHODS
    from iglnav_geo.robot.loop import open_source, run_robot
    from iglnav_geo.sim import get_protocol

    if steps < 1:
        raise ConfigError(f"{steps} steps", "--steps", "a positive number")
    if odometry not in ("none", "auto") and odometry not in METHODS:
        raise ConfigError(f"unknown odometry '{odometry}'", "--odometry", " or ".join((*METHODS, "auto", "none")))
    check_out_dir(out, "--out")
    goal_image = None
    if goal_photo is not None:
        from iglnav_geo.cli.cmd_localize import read_goal

        goal_image = read_goal(goal_photo, goal_depth, goal_camera, goal_hfov)  # the same checks as localize
    elif goal_camera is not None or goal_hfov is not None or goal_depth is not None:
        raise ConfigError("a goal camera, field of view or depth without a goal photo", "--goal-photo",
                          "--goal-photo IMG with them")
    if goal_image is not None and agent not in ("igl", "match-only"):
        raise ConfigError(f"agent '{agent}' does not look for a goal photo", "--agent", "igl or match-only")
    pr = get_protocol("nrns")
    replay = not source.startswith("sim:")
    # a hand-held replay has no floor height and may roll
    options = {"goal_height_range_m": None, "max_roll_deg": None} if agent == "igl" and replay else {}
    if config_file:
        from iglnav_geo.config import read_config_mapping
        from iglnav_geo.navigate.agents import check_agent_options

        options.update(check_agent_options(agent, read_config_mapping(config_file), where=config_file))
    ag = make_agent(agent, pr, seed=seed, **options)
    if getattr(ag, "privileged", False):
        raise ConfigError(f"agent '{agent}' is privileged (it needs an episode's goal from the simulator)", "--agent",
                          "a non-privileged agent (random) for run-robot; run privileged agents with iglnav navigate")
    gt_for_score = None
    if source.startswith("sim:"):
        from iglnav_geo.robot.base import SimRobot
        from iglnav_geo.sim import ActuationNoise, Simulator, load_scene

        sim = Simulator(load_scene(source[4:]), pr, noise=ActuationNoise(), seed=seed)
        rng = np.random.default_rng(seed)
        start = sim.grid.sample_navigable(rng, component=sim.grid.largest_component(), min_clearance=0.3)
        sim.reset(np.array([start[0], start[1], 0.0]), float(rng.uniform(-np.pi, np.pi)))
        robot = SimRobot(sim)
        motion = (pr.forward_step_m, pr.turn_angle)
    else:
        robot = open_source(source, frames=parse_slice(frames), color_topic=color_topic, depth_topic=depth_topic,
                            info_topic=info_topic, max_dt=max_dt)
        motion = None
    try:
        first = robot.observe()
        if odometry == "auto":
            odometry = "slam" if first.T_world_cam is None else "none"
        if goal_image is not None:
            goal = EpisodeGoal(rgb=goal_image.rgb, camera=goal_image.camera, protocol=pr, episode_id=goal_image.name,
                               depth=goal_image.depth, hfov_hint=goal_image.hfov_hint)
        else:
            goal = EpisodeGoal(rgb=first.rgb, camera=first.camera, protocol=pr, episode_id="run-robot")
        run = run_robot(robot, ag, goal, max_steps=steps, odometry=None if odometry == "none" else odometry,
                        motion=motion, progress=lambda it: progress(it, total=steps, desc="run-robot"))
        if goal_image is not None and hasattr(ag, "refine_goal"):
            ag.refine_goal()  # the fine stage on the whole map, from the estimate found on the way
        if hasattr(robot, "ground_truth"):
            gt_for_score = robot.ground_truth()
    finally:
        robot.close()
    outdir = Path(out)
    summary = {"source": source, "agent": agent, "odometry": odometry, **run.summary(), "out": str(outdir),
               "ate_rmse_m": None}
    have = [p for p in run.poses if p is not None]
    if len(have) == len(run.poses) and have:
        from iglnav_geo.data import write_tum_trajectory

        P = np.stack(have)
        write_tum_trajectory(outdir / "trajectory.txt", run.timestamps, P)
        if gt_for_score is not None and len(gt_for_score) >= len(P) and len(P) >= 2:
            from iglnav_geo.odometry import ate_rmse

            summary["ate_rmse_m"] = ate_rmse(P, gt_for_score[:len(P)])
    if goal_image is not None:
        summary["goal"] = goal_summary(ag, run)
        Tg = summary["goal"]["T_world_cam"]
        if Tg is not None and gt_for_score is not None and len(gt_for_score) and run.poses and \
                run.poses[0] is not None and replay:
            # the same goal pose in the source's ground-truth world, aligned at the first frame (for scoring)
            T = np.asarray(gt_for_score[0]) @ np.linalg.inv(np.asarray(run.poses[0])) @ np.asarray(Tg)
            summary["goal"]["T_world_cam_ground_truth_world"] = T.tolist()
    atomic_write_json(outdir / "run.json", {"summary": summary, "actions": run.actions,
                                            "health": [h.to_dict() for h in run.health]})
    if json_out:
        print_json(summary)
        return
    tr = summary["tracking"]
    echo(f"{source}: {run.steps} steps by '{agent}', {len(run.poses)} frames, odometry {odometry}: "
         f"{tr['ok']} ok / {tr['degraded']} degraded / {tr['lost']} lost"
         + (f", ATE {100 * summary['ate_rmse_m']:.2f} cm" if summary["ate_rmse_m"] is not None else "")
         + f" -> {outdir}")
    if goal_image is not None:
        g = summary["goal"]
        fired = "never" if g["stopper_first_fired_step"] is None else f"first at step {g['stopper_first_fired_step']}"
        if g["T_world_cam"] is None:
            echo(f"goal photo {goal_photo}: stopper fired {fired}; goal not localized")
        else:
            p = np.asarray(g["T_world_cam"])[:3, 3]
            echo(f"goal photo {goal_photo}: stopper fired {fired}; goal localized at step {g['found_step']} "
                 f"({g['source']}) at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m")


def goal_summary(agent, run) -> dict:
    """What a goal-photo run found: when the stopper fired, the goal pose, the step and the stage that found it."""
    rep = agent.report() if hasattr(agent, "report") else {}
    fires = [d["step"] for d in rep.get("stopper_decisions", []) if d.get("fire")]
    return {"stopper_first_fired_step": fires[0] if fires else None, "stopper_fired_steps": fires[:100],
            "T_world_cam": rep.get("goal_T_world_cam"), "found_step": rep.get("goal_step"),
            "source": rep.get("goal_source"), "fine": rep.get("fine", [])[:20], "stopped": run.stopped}


@app.command("odometry-drift")
def odometry_drift(
    scene: str = typer.Argument("builtin:apartment-0", help="simulator SCENE (mesh or builtin:apartment-SEED)"),
    episodes: int = typer.Option(3, "--episodes", help="number of episodes"),
    steps: int = typer.Option(60, "--steps", help="agent actions per episode"),
    agent: str = typer.Option("random", "--agent", help="random or explore (frontier exploration)"),
    protocol: str = typer.Option("nrns", "--protocol", help="protocol: agent camera, step and turn"),
    seed: int = typer.Option(0, "--seed", help="seed of starts, agent and noise"),
    noise: float = typer.Option(1.0, "--noise", help="actuation-noise multiplier (1 = LoCoBot-like)"),
    methods: str = typer.Option("kiss-icp,slam", "--methods",
                                help="comma-separated odometry methods (METHOD:s5 = the session-5 tracker, "
                                     "METHOD:lite = a cheaper KISS-ICP)"),
    min_range: Optional[float] = typer.Option(None, "--min-range", help="nearest depth KISS-ICP uses (m), 0.2"),
    out: Optional[str] = typer.Option(None, "--out", help="also write the JSON report here"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Drift per metre travelled in the simulator under actuation noise: dead reckoning vs odometry correction.

    Example: iglnav odometry-drift builtin:apartment-0 --episodes 3 --steps 60 --methods kiss-icp,combined
    """
    from iglnav_geo.cli.common import check_out_file, echo, print_json, progress, set_quiet
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.io_utils import atomic_write_json
    from iglnav_geo.odometry import METHODS
    from iglnav_geo.pipelines.drift import AGENTS, VARIANTS, drift_report, parse_method

    set_quiet(quiet)

    ms = tuple(m.strip() for m in methods.split(",") if m.strip())
    bad = []
    for m in ms:
        try:
            parse_method(m)
        except ConfigError:
            bad.append(m)
    if bad or not ms:
        raise ConfigError(f"unknown odometry method(s) {bad or methods!r}", "--methods",
                          f"{', '.join(METHODS)} (optionally ':{', :'.join(VARIANTS)})")
    if agent not in AGENTS:
        raise ConfigError(f"unknown agent '{agent}'", "--agent", " or ".join(AGENTS))
    from iglnav_geo.sim.protocols import PROTOCOLS

    if protocol not in PROTOCOLS:
        raise ConfigError(f"unknown protocol '{protocol}'", "--protocol", ", ".join(PROTOCOLS))
    if noise < 0:
        raise ConfigError(f"noise multiplier {noise}", "--noise", ">= 0")
    if min_range is not None and not 0 <= min_range < 5:
        raise ConfigError(f"min range {min_range}", "--min-range", "0 <= metres < 5")
    if out:
        check_out_file(out, "--out", (".json",))
    rep = drift_report(scene, episodes=episodes, steps=steps, seed=seed, noise_multiplier=noise, methods=ms,
                       min_range=min_range, agent=agent, protocol=protocol,
                       progress=lambda it: progress(it, total=episodes, desc="drift episodes"))
    if out:
        atomic_write_json(out, rep)
    if json_out:
        print_json(rep)
        return
    echo(f"{episodes} episodes x {steps} steps of a{'n' if agent[0] in 'aeiou' else ''} {agent} agent in {scene} "
         f"({rep['protocol']}), actuation noise x{noise:g}, {rep['collisions']} collisions, {rep['frames']} frames, "
         f"{rep['path_m']:.1f} m")
    for k, v in rep["summary"].items():
        extra = (f", {v['frames_lost']} frames lost, {v['frames_degraded']} degraded" if "frames_lost" in v else "")
        if "frames_relocalized" in v:
            extra += f", {v['frames_relocalized']} relocalized"
        if "cpu_seconds_per_frame_median" in v:
            extra += f", {1000 * v['cpu_seconds_per_frame_median']:.0f} ms CPU per frame"
        if v["drift_per_m_mean"] is None:  # no episode moved
            echo(f"{k:>15}: no distance travelled, ATE {100 * v['ate_rmse_m_mean']:.2f} cm" + extra)
            continue
        echo(f"{k:>15}: drift {100 * v['drift_per_m_mean']:.2f} % of distance, heading "
             f"{v['heading_deg_per_m_mean']:.2f} deg/m, ATE {100 * v['ate_rmse_m_mean']:.2f} cm" + extra)

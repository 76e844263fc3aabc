"""``iglnav run-robot SOURCE``: an agent drives a robot (recorded replay, ROS bag, RealSense, or the simulator),
odometry tracking its poses; ``iglnav odometry-drift SCENE``: drift per metre in the simulator, with and without
odometry correcting the actuation noise."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from iglnav_geo.cli.app import app


@app.command("run-robot")
def run_robot_cmd(
    source: str = typer.Argument(..., help="dataset folder (replay) | ROS bag (.bag, ROS 2 folder, .db3, .mcap) | "
                                           "realsense | sim:SCENE (e.g. sim:builtin:apartment-0)"),
    out: str = typer.Option(..., "--out", "-o", help="output folder: trajectory.txt (TUM), run.json; with "
                                                     "--goal-photo also goal_pose.json and goal.png"),
    agent: str = typer.Option("random", "--agent",
                              help="igl | match-only (they look for --goal-photo, which they need) | random | "
                                   "explore | frontier (privileged agents such as the oracle need an episode's "
                                   "goal: run them with iglnav navigate)"),
    steps: int = typer.Option(100, "--steps", help="at most this many actions (a replay ends at its last frame)"),
    odometry: str = typer.Option("auto", "--odometry",
                                 help="auto (= slam: a robot has no poses; a replay's recorded poses and the "
                                      "simulator's true ones only score the run) | slam | kiss-icp | open3d | "
                                      "combined | none (no odometry: the agent gets the replay's recorded poses "
                                      "or the simulator's; refused for a bag or RealSense)"),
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
    the agent looks for that photo: OUT/goal_pose.json holds the goal camera (camera-to-world) in the odometry
    frame (the first camera: x right, y down, z forward), rotated to gravity (z up; gravity estimated from the
    map's floor and table normals) and, for a replay with recorded poses, in the recording's world; OUT/goal.png
    shows the path and the goal camera on the map from above beside the photo and the map's render at the goal.
    run.json says when the stopper fired and what the final fine pass on the whole map found.

    Example: iglnav run-robot ../shared/data/7scenes-redkitchen --frames 0:50 --agent random --out runs/robot

    Example: iglnav run-robot ../shared/data/7scenes-redkitchen --agent igl --goal-photo goal.png
    --goal-camera cam.json --out runs/robot-goal
    """
    from iglnav_geo.cli.common import check_out_dir, print_json, progress, set_quiet
    from iglnav_geo.pipelines.run_robot import RobotJob, run

    set_quiet(quiet)
    topics = {"color_topic": color_topic, "depth_topic": depth_topic, "info_topic": info_topic, "max_dt": max_dt}
    job = RobotJob(source=source, out=out, agent=agent, steps=steps, odometry=odometry, seed=seed, frames=frames,
                   topics={k: v for k, v in topics.items() if v is not None}, goal_photo=goal_photo)
    check_out_dir(out, "--out")
    job.goal = _read_goal(goal_photo, goal_depth, goal_camera, goal_hfov)
    job.agent_options = _agent_options(agent, config_file)
    job.validate()
    res = run(job, progress=lambda it: progress(it, desc="run-robot"))
    if json_out:
        print_json(res["summary"])
        return
    _print_run(res)


def _read_goal(goal_photo, goal_depth, goal_camera, goal_hfov):
    from iglnav_geo.errors import ConfigError

    if goal_photo is not None:
        from iglnav_geo.cli.cmd_localize import read_goal

        return read_goal(goal_photo, goal_depth, goal_camera, goal_hfov)  # the same checks as localize
    if goal_camera is not None or goal_hfov is not None or goal_depth is not None:
        raise ConfigError("a goal camera, field of view or depth without a goal photo", "--goal-photo",
                          "--goal-photo IMG with them")
    return None


def _agent_options(agent: str, config_file) -> dict:
    if not config_file:
        return {}
    from iglnav_geo.config import read_config_mapping
    from iglnav_geo.navigate.agents import check_agent_options

    return check_agent_options(agent, read_config_mapping(config_file), where=config_file)


def _print_run(res: dict) -> None:
    from iglnav_geo.cli.common import echo

    s = res["summary"]
    tr = s["tracking"]
    echo(f"{s['source']}: {s['steps']} steps by '{s['agent']}', {s['frames']} frames, odometry {s['odometry']}: "
         f"{tr['ok']} ok / {tr['degraded']} degraded / {tr['lost']} lost"
         + (f", ATE {100 * s['ate_rmse_m']:.2f} cm" if s["ate_rmse_m"] is not None else "")
         + f" -> {s['out']}")
    g = s.get("goal")
    if g is None:
        return
    if g["stopper_checks"] == 0:
        stopper = "the stopper was never asked"
    elif g["stopper_first_fired_step"] is None:
        stopper = f"the stopper did not fire in {g['stopper_checks']} checks"
    else:
        stopper = (f"the stopper fired at {len(g['stopper_fired_steps'])} of {g['stopper_checks']} checks, first "
                   f"at step {g['stopper_first_fired_step']}")
    photo = Path(g["photo"]).name if g.get("photo") else "the goal photo"
    if g["T_world_cam"] is None:
        echo(f"goal photo {photo}: {stopper}; goal not localized")
    else:
        echo(f"goal photo {photo}: {stopper}; goal localized at step {g['found_step']} ({g['source']})")
    f = g.get("final_fine")
    if f is not None:
        echo(f"final fine pass on the whole map: {f['status']}" + (f" ({f['reason']})" if f.get("reason") else "")
             + ("; the pose it found is kept" if f.get("kept") else "; the estimate above is kept"))
    p = res["goal_pose"]
    if p["T_world_cam"] is not None:
        echo(f"goal camera at {_xyz(p['T_world_cam'])} m in {p['frame']}")
        ga = p.get("gravity_aligned") or {}
        if "position_m" in ga:
            echo(f"  gravity-aligned (z up, origin at the first camera): {_xyz(ga['T_world_cam'])} m, heading "
                 f"{ga['heading_deg']:.0f} deg, pitch {ga['pitch_deg']:.0f} deg ({ga['gravity']})")
        gw = p.get("ground_truth_world")
        if gw:
            echo(f"  in {gw['frame']}: {_xyz(gw['T_world_cam'])} m")
    echo("wrote " + ", ".join(res["files"]))


def _xyz(T) -> str:
    import numpy as np

    t = np.asarray(T)[:3, 3]
    return f"({t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f})"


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
                                help="comma-separated odometry methods (METHOD:nofallback = KISS-ICP without its "
                                     "dense fallback, METHOD:lite = a cheaper KISS-ICP)"),
    min_range: Optional[float] = typer.Option(None, "--min-range", help="nearest depth KISS-ICP uses (m), 0.2"),
    out: Optional[str] = typer.Option(None, "--out", help="also write the JSON report here"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Drift per metre travelled in the simulator under actuation noise: dead reckoning vs odometry correction.

    Example: iglnav odometry-drift builtin:apartment-0 --episodes 3 --steps 60 --methods kiss-icp,combined
    """
    from iglnav_geo.cli.common import print_json, progress, set_quiet
    from iglnav_geo.io_utils import atomic_write_json
    from iglnav_geo.pipelines.drift import drift_report

    set_quiet(quiet)
    ms = _check_drift(methods, agent, protocol, noise, min_range, out)
    rep = drift_report(scene, episodes=episodes, steps=steps, seed=seed, noise_multiplier=noise, methods=ms,
                       min_range=min_range, agent=agent, protocol=protocol,
                       progress=lambda it: progress(it, total=episodes, desc="drift episodes"))
    if out:
        atomic_write_json(out, rep)
    if json_out:
        print_json(rep)
        return
    _print_drift(rep, scene, episodes, steps, agent, noise)


def _check_drift(methods: str, agent: str, protocol: str, noise: float, min_range, out) -> tuple:
    """odometry-drift's options checked before any work; returns the odometry methods."""
    from iglnav_geo.cli.common import check_out_file
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.odometry import METHODS
    from iglnav_geo.pipelines.drift import AGENTS, VARIANTS, parse_method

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
    return ms


def _print_drift(rep: dict, scene: str, episodes: int, steps: int, agent: str, noise: float) -> None:
    from iglnav_geo.cli.common import echo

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

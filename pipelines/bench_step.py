"""``iglnav bench step``: the agent's step latency (map update, coarse search, stopper, planning), the fine stage
counted apart, at the default resolution (320x240 agent camera, NRNS/free-view protocol).

Measured in the same run on the same episode of ``builtin:apartment-0`` (free-view wide):

* ``igl``: every stage at the agent's default rates (``IglConfig``); per stage medians from the agent's timers;
* ``explore`` (the reference): occupancy + frontiers + FMM only, the part every agent shares;
* the simulator's own render per step (not part of the agent) for scale.

Targets (2 cores): median ``igl`` step <= 150 ms; a 500-step episode <= 2 min (``episode_500_s`` is the measured
sum of the agent's step times over the steps run, scaled to 500 when fewer were run, as ``--quick`` does).
"""
from __future__ import annotations

import time

import numpy as np


def _run_agent(name: str, steps: int, seed: int = 0) -> dict:
    from iglnav_geo.navigate.agents import EpisodeGoal, Observation, make_agent
    from iglnav_geo.sim.episodes import generate_episodes
    from iglnav_geo.sim.motion import Simulator
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.pipelines.navigate_eval import runner_module
    from iglnav_geo.sim.scenes import load_scene

    pr = get_protocol("freeview-wide")
    scene = load_scene("builtin:apartment-0")
    ep = generate_episodes(scene, pr, 3, seed, scene_id="builtin:apartment-0").episodes[-1]  # the hard one
    sim = Simulator(scene, pr, seed=seed)
    goal, _ = runner_module().goal_for(sim, ep)
    agent = make_agent(name, pr, seed=seed)
    agent.reset(EpisodeGoal(rgb=goal.rgb, camera=goal.camera, protocol=pr, episode_id=ep.episode_id))
    frame = sim.reset(ep.start_position, ep.start_yaw)
    collided, render, wall = False, [], []
    t_all = time.perf_counter()
    while not sim.done and sim.steps < steps:
        t = time.perf_counter()
        a = agent.act(Observation(frame=frame, step=sim.steps, collided=collided))
        wall.append(time.perf_counter() - t)
        t = time.perf_counter()
        res = sim.step(a)
        render.append(time.perf_counter() - t)
        frame, collided = res.frame, res.collided
    timing = agent.timing
    fine = float(sum(timing.get("fine", [])))
    step = np.asarray(timing["step"])
    out = {"agent": name, "steps": int(len(step)), "step_median_s": float(np.median(step)),
           "step_p90_s": float(np.percentile(step, 90)), "step_max_s": float(step.max()),
           "fine_total_s": fine, "fine_calls": len(timing.get("fine", [])),
           "stage_median_s": {k: float(np.median(v)) for k, v in timing.items() if v and k not in ("step",)},
           "stage_calls": {k: len(v) for k, v in timing.items()},
           "sim_render_median_s": float(np.median(render)),
           "steps_total_s": float(step.sum()), "wall_s": time.perf_counter() - t_all,
           "episode_500_s": float(step.sum() * 500.0 / max(len(step), 1)), "stopped_at": int(sim.steps)}
    return out


def run(quick: bool = False) -> dict:
    import os

    steps = 80 if quick else 500
    ref = _run_agent("explore", steps)
    res = {"protocol": "freeview-wide", "scene": "builtin:apartment-0", "agent_camera": "320x240, HFOV 120 deg",
           "cpu_count": os.cpu_count(), "load_average_1min": os.getloadavg()[0], "reference_explore": ref}
    try:
        igl = _run_agent("igl", steps)
    except Exception as e:  # a missing stage: report the reference and why igl could not be timed
        res["igl"] = {"error": f"{type(e).__name__}: {e}"}
        return res
    res["igl"] = igl
    res["igl_vs_explore_step"] = igl["step_median_s"] / max(ref["step_median_s"], 1e-9)
    res["meets_150ms_step"] = igl["step_median_s"] <= 0.150
    res["meets_2min_episode"] = igl["episode_500_s"] <= 120.0
    return res

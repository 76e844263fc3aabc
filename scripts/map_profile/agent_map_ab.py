"""The igl agent's own map timer (``timing["map"]``) with this branch's GaussianMap and with the reference
``map.py`` (a git revision), the same episode in one process: identical maps give identical trajectories, so the
two runs integrate the same frames.

    .venv/bin/python scripts/map_profile/agent_map_ab.py --steps 120 --scene builtin:apartment-7
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def _run(scene_id: str, steps: int, seed: int) -> dict:
    from iglnav_geo.navigate.agents import EpisodeGoal, Observation, make_agent
    from iglnav_geo.pipelines.navigate_eval import runner_module
    from iglnav_geo.sim.episodes import generate_episodes
    from iglnav_geo.sim.motion import Simulator
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene

    pr = get_protocol("freeview-wide")
    scene = load_scene(scene_id)
    ep = generate_episodes(scene, pr, 3, seed, scene_id=scene_id).episodes[-1]
    sim = Simulator(scene, pr, seed=seed)
    goal, _ = runner_module().goal_for(sim, ep)
    agent = make_agent("igl", pr, seed=seed)
    agent.reset(EpisodeGoal(rgb=goal.rgb, camera=goal.camera, protocol=pr, episode_id=ep.episode_id))
    frame, collided = sim.reset(ep.start_position, ep.start_yaw), False
    while not sim.done and sim.steps < steps:
        a = agent.act(Observation(frame=frame, step=sim.steps, collided=collided))
        res = sim.step(a)
        frame, collided = res.frame, res.collided
    t = agent.timing
    mp = np.asarray(t["map"])
    return {"steps": len(t["step"]), "map_calls": len(mp), "map_median_ms": 1e3 * float(np.median(mp)),
            "map_mean_ms": 1e3 * float(mp.mean()), "map_max_ms": 1e3 * float(mp.max()),
            "step_median_ms": 1e3 * float(np.median(t["step"])), "step_mean_ms": 1e3 * float(np.mean(t["step"])),
            "gaussians": len(agent.map), "final_xy": [float(v) for v in sim.state.position[:2]]
            if hasattr(sim, "state") else None}


def main() -> None:
    import iglnav_geo.gaussians.map as live
    from compare import _reference_module

    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="builtin:apartment-7")
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ref", default="main")
    a = ap.parse_args()
    ref = _reference_module(a.ref)
    new_cls = live.GaussianMap
    _run(a.scene, 6, a.seed)  # warm-up (imports, predictor, first-call costs) so neither timed run pays them
    out = {"load_average_1min_start": os.getloadavg()[0]}
    live.GaussianMap = ref.GaussianMap
    out["ref"] = _run(a.scene, a.steps, a.seed)
    live.GaussianMap = new_cls
    out["new"] = _run(a.scene, a.steps, a.seed)
    out["load_average_1min_end"] = os.getloadavg()[0]
    out["map_mean_ratio_new_over_ref"] = out["new"]["map_mean_ms"] / out["ref"]["map_mean_ms"]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

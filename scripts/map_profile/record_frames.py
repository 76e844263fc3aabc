"""Record the simulator frames an agent sees (default: ``explore`` on ``builtin:apartment-7``, free-view wide,
320x240 HFOV 120) to a pickle, so that map integration can be profiled on the agent's own frames without the agent.

    .venv/bin/python scripts/map_profile/record_frames.py --steps 300 --out /tmp/w23_frames.pkl
"""
from __future__ import annotations

import argparse
import pickle


def main() -> None:
    from iglnav_geo.navigate.agents import EpisodeGoal, Observation, make_agent
    from iglnav_geo.pipelines.navigate_eval import runner_module
    from iglnav_geo.sim.episodes import generate_episodes
    from iglnav_geo.sim.motion import Simulator
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene

    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="builtin:apartment-7")
    ap.add_argument("--agent", default="explore")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    pr = get_protocol("freeview-wide")
    scene = load_scene(a.scene)
    ep = generate_episodes(scene, pr, 3, a.seed, scene_id=a.scene).episodes[-1]
    sim = Simulator(scene, pr, seed=a.seed)
    goal, _ = runner_module().goal_for(sim, ep)
    agent = make_agent(a.agent, pr, seed=a.seed)
    agent.reset(EpisodeGoal(rgb=goal.rgb, camera=goal.camera, protocol=pr, episode_id=ep.episode_id))
    frame = sim.reset(ep.start_position, ep.start_yaw)
    frames, collided = [], False
    while not sim.done and sim.steps < a.steps:
        frames.append(frame)
        act = agent.act(Observation(frame=frame, step=sim.steps, collided=collided))
        res = sim.step(act)
        frame, collided = res.frame, res.collided
    with open(a.out, "wb") as fh:
        pickle.dump(frames, fh)
    print(f"{len(frames)} frames -> {a.out}")


if __name__ == "__main__":
    main()

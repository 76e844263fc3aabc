"""The protocol's declared ``agent_pose``: what pose a non-privileged agent's frames carry in an episode run
(``gt`` the true camera pose, ``noisy`` the dead-reckoned one under actuation noise, ``none`` no pose), recorded in
every result."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from iglnav_geo.errors import ConfigError
from iglnav_geo.sim.protocols import ActuationNoise, Protocol, get_protocol
from iglnav_geo.sim.scenes import load_scene

PLAN = ["move_forward", "turn_left", "move_forward", "move_forward", "turn_right", "move_forward", "move_forward"]


class Recorder:
    """A non-privileged agent that follows a fixed plan and keeps everything it was shown."""

    privileged = False

    def __init__(self):
        self.seen = []

    def reset(self, goal) -> None:
        self.goal = goal

    def act(self, obs) -> str:
        self.seen.append(obs)
        return PLAN[obs.step] if obs.step < len(PLAN) else "stop"


@pytest.fixture(scope="module")
def world():
    from iglnav_geo.sim.episodes import generate_episodes

    scene = load_scene("builtin:apartment-0")
    pr = replace(get_protocol("nrns"), agent_width=64, agent_height_px=48)
    ep = generate_episodes(scene, pr, 1, seed=1).episodes[0]
    return scene, pr, ep


def _run(world, agent_pose, noise=None):
    from iglnav_geo.pipelines.run_episodes import run_episode
    from iglnav_geo.sim.motion import Simulator

    scene, pr, ep = world
    sim = Simulator(scene, replace(pr, agent_pose=agent_pose), noise=noise, seed=4)
    agent = Recorder()
    run = run_episode(sim, agent, ep)
    true_poses = [sim.camera_pose(s) for s in run.trajectory]
    return agent, run, true_poses


def test_under_none_the_agent_never_sees_a_pose(world):
    agent, run, _ = _run(world, "none", ActuationNoise())
    assert len(agent.seen) == len(PLAN) + 1 and run.row["agent_pose"] == "none"
    for obs in agent.seen:
        assert obs.frame is not None and obs.frame.T_world_cam is None and obs.state is None
        assert obs.frame.rgb.shape == (48, 64, 3)                      # the observation itself is all there
    assert not agent.goal.privileged                                   # nor through the goal


def test_under_gt_the_frames_carry_the_true_pose(world):
    agent, run, true_poses = _run(world, "gt", ActuationNoise())
    assert run.row["agent_pose"] == "gt"
    for obs in agent.seen:
        np.testing.assert_allclose(obs.frame.T_world_cam, true_poses[obs.step], atol=1e-12)


def test_under_noisy_the_frames_carry_the_dead_reckoned_pose(world):
    from iglnav_geo.robot.loop import dead_reckoning

    scene, pr, _ = world
    agent, run, true_poses = _run(world, "noisy", ActuationNoise(multiplier=3.0))
    assert run.row["agent_pose"] == "noisy"
    dr = dead_reckoning(PLAN, pr.forward_step_m, pr.turn_angle, true_poses[0])
    for obs in agent.seen:
        np.testing.assert_allclose(obs.frame.T_world_cam, dr[obs.step], atol=1e-9)
    # the start is known; after a few noisy steps the believed pose is off the true one by centimetres
    np.testing.assert_allclose(agent.seen[0].frame.T_world_cam, true_poses[0], atol=1e-12)
    err = np.linalg.norm(agent.seen[-1].frame.T_world_cam[:3, 3] - true_poses[len(PLAN)][:3, 3])
    assert 0.005 < err < 0.5


def test_agent_pose_is_validated_and_in_the_results_config():
    with pytest.raises(ConfigError, match="agent pose 'oracle'"):
        Protocol.from_dict({**get_protocol("nrns").to_dict(), "agent_pose": "oracle"})
    assert get_protocol("nrns").to_dict()["agent_pose"] == "gt"

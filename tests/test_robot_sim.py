"""The simulator as a robot: odometry seeded with the commanded steps corrects Habitat-style actuation noise."""
from __future__ import annotations

import pytest

from iglnav_geo.errors import ConfigError


def test_odometry_drifts_less_than_dead_reckoning_in_the_simulator():
    from iglnav_geo.pipelines.drift import drift_report

    rep = drift_report("builtin:apartment-0", episodes=1, steps=16, seed=0, noise_multiplier=2.0,
                       methods=("kiss-icp",))
    row = rep["per_episode"][0]
    assert row["path_m"] > 0.5
    dr, ki = row["dead_reckoning"], row["kiss-icp"]
    assert ki["final_error_m"] < dr["final_error_m"]
    assert ki["ate_rmse_m"] < 0.03 and ki["ate_rmse_m"] < 0.5 * dr["ate_rmse_m"]
    assert set(rep["summary"]) == {"dead_reckoning", "kiss-icp"}


def test_run_robot_in_the_simulator_with_the_random_agent():
    import numpy as np

    from iglnav_geo.navigate.agents import EpisodeGoal, make_agent
    from iglnav_geo.odometry import ate_rmse
    from iglnav_geo.robot.base import SimRobot
    from iglnav_geo.robot.loop import run_robot
    from iglnav_geo.sim import ActuationNoise, Simulator, get_protocol, load_scene

    pr = get_protocol("nrns")
    sim = Simulator(load_scene("builtin:apartment-0"), pr, noise=ActuationNoise(), seed=3)
    rng = np.random.default_rng(3)
    start = sim.grid.sample_navigable(rng, component=sim.grid.largest_component(), min_clearance=0.3)
    sim.reset(np.array([start[0], start[1], 0.0]), 0.3)
    robot = SimRobot(sim)
    assert robot.observe().T_world_cam is None
    goal = EpisodeGoal(rgb=np.zeros((240, 320, 3), np.uint8), camera=pr.agent_camera(), protocol=pr)
    run = run_robot(robot, make_agent("random", pr, seed=3), goal, max_steps=10,
                    motion=(pr.forward_step_m, pr.turn_angle))
    assert run.steps == 10 and len(run.poses) == 10
    gt = robot.ground_truth()[:10]
    est = gt[0] @ np.stack(run.poses)
    err = np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)
    # this seed walks into a wall (the view becomes a close flat wall, then too close for depth): tracking must say
    # so on every frame whose error has grown, not drift silently
    assert sim.collisions > 0
    assert all(h.status != "ok" for h, e in zip(run.health, err) if e > 0.03)
    assert any(h.status == "lost" for h in run.health)
    # until tracking first reports the frame lost, the estimate holds (frames 0..k-1: the first 5 on the procedural
    # textures; in the photo-textured apartment the start already faces the wall closely, flagged weak_geometry /
    # few_points from frame 0, and frame 4 is lost)
    k = next((i for i, h in enumerate(run.health) if h.status == "lost"), len(run.health))
    assert k >= 3 and err[:k].max() < 0.03 and ate_rmse(np.stack(run.poses)[:k], gt[:k]) < 0.02, (k, err)
    with pytest.raises(ConfigError, match="unknown action 'fly'"):
        robot.act("fly")

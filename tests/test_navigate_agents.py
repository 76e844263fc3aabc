"""Agents: match-only's ORB + PnP on observed depth finds a goal camera; frontier / igl wiring on a real map."""
from __future__ import annotations

import math

import numpy as np
import pytest


@pytest.fixture(scope="module")
def world():
    from iglnav_geo.sim.episodes import generate_episodes
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene

    pr = get_protocol("freeview-wide")
    scene = load_scene("builtin:apartment-7")
    eps = generate_episodes(scene, pr, 6, seed=4, scene_id="builtin:apartment-7")
    return pr, scene, eps


def test_match_only_solves_the_goal_camera_from_observed_depth(world):
    """The agent camera 0.5 m and 1 m behind the goal camera, level, same heading: the goal pose from ORB and PnP
    on the observation's own depth lands within 30 cm (ground plane) / 8 deg (the goal photo has another camera and
    pitch)."""
    import iglnav_geo.localize.matching  # noqa: F401
    from iglnav_geo.navigate.agents import EpisodeGoal, make_agent
    from iglnav_geo.pipelines.navigate_eval import goal_error
    from iglnav_geo.sim.motion import camera_pose
    from iglnav_geo.sim.sensor import render_frame, render_rgbd

    pr, scene, eps = world
    solved = 0
    tried = 0
    for ep, back in [(e, b) for e in eps.episodes for b in (0.5, 1.0)]:
        gc = ep.goal_camera
        rgb, _ = render_rgbd(scene, gc.camera, gc.T_world_cam)
        agent = make_agent("match-only", pr, seed=0, min_inliers=20)
        agent.reset(EpisodeGoal(rgb=rgb, camera=gc.camera, protocol=pr))
        z = np.asarray(gc.T_world_cam)[:3, 2]
        yaw = math.atan2(z[1], z[0])
        base = np.array([*np.asarray(gc.T_world_cam)[:2, 3] - back * np.array([math.cos(yaw), math.sin(yaw)]), 0.0])
        T = camera_pose(base, yaw, pr.camera_height_m)
        frame = render_frame(scene, pr.agent_camera(), T)
        tried += 1
        est = agent.solve(frame)
        if est is None:
            continue
        err = goal_error(est, gc.T_world_cam)
        assert err["xy_m"] < 0.3 and err["rotation_deg"] < 8.0, err  # when it answers, it is near enough to drive to
        solved += 1
    assert tried == 12 and solved >= 3, f"solved {solved} of {tried}"  # measured: 4 of 12


@pytest.mark.slow
def test_frontier_agent_runs_the_coarse_search_on_its_own_map(world, tmp_path):
    import iglnav_geo.localize.coarse  # noqa: F401
    from iglnav_geo.navigate.agents import EpisodeGoal, Observation, make_agent
    from iglnav_geo.sim.motion import Simulator
    from iglnav_geo.sim.sensor import render_rgbd

    pr, scene, eps = world
    ep = eps.episodes[0]
    gc = ep.goal_camera
    rgb, _ = render_rgbd(scene, gc.camera, gc.T_world_cam)
    agent = make_agent("frontier", pr, seed=0, give_up_after=30)
    agent.reset(EpisodeGoal(rgb=rgb, camera=gc.camera, protocol=pr))
    sim = Simulator(scene, pr)
    frame, collided = sim.reset(ep.start_position, ep.start_yaw), False
    while not sim.done:
        res = sim.step(agent.act(Observation(frame=frame, step=sim.steps, collided=collided)))
        frame, collided = res.frame, res.collided
    assert sim.stopped and sim.steps == 31
    assert len(agent.timing["coarse"]) >= 1 and agent.last_bev_score is not None
    assert len(agent.map) > 1000
    sa = agent.last_bev_score[0]
    assert sa.max() <= 1.0 and sa.max() > 0


@pytest.mark.slow
def test_igl_runs_every_stage_through_the_evaluator(world, tmp_path):
    """igl through ``evaluate`` for 40 steps of an easy episode: the map, the coarse search and the stopper (here
    at the agent's pose every 4 steps, off by default) run at their rates, their decisions land in results.json
    (not a success test: see the README's benchmark)."""
    import iglnav_geo.localize.stopper  # noqa: F401
    from iglnav_geo.pipelines.navigate_eval import evaluate
    from iglnav_geo.sim.episodes import EpisodeSet, save_episodes

    pr, scene, eps = world
    easy = [e for e in eps.episodes if e.difficulty == "easy"][:1]
    p = tmp_path / "easy.json.gz"
    save_episodes(p, EpisodeSet(easy, eps.meta))
    # observation fixes and renders at weak PnP poses off: the camera image, matched every step, finds this goal
    # (a render at its weak PnP pose, step 7) before the first coarse search, which a known goal stops
    res = evaluate(str(p), "igl", str(tmp_path / "igl"),
                   agent_options={"give_up_after": 40, "stopper_every": 4, "obs_min_inliers": 10 ** 6,
                                  "obs_hypothesis_inliers": 0})
    row = res["episodes"][0]
    assert row["error"] is None, row.get("traceback")
    a = row["agent"]
    assert row["steps"] <= 41
    assert a["median_seconds"]["map"] is not None and a["median_seconds"]["coarse"] is not None
    checks = [d for d in a["stopper_decisions"] if d["at"] == "agent"]
    assert len(checks) >= 40 // 4 and all(isinstance(d["inliers"], int) and d["inliers"] >= 0 for d in checks)
    fired = [d for d in checks if d["fire"]]
    assert len(a["fine"]) >= min(1, len(fired))  # every firing went to the fine stage
    assert (tmp_path / "igl" / "episodes" / f"{row['episode_id']}.png").is_file()


@pytest.mark.slow
def test_igl_succeeds_on_one_easy_episode(tmp_path):
    """The benchmark's first free-view episode (builtin:apartment-11, narrow FOV, seed 1000: easy, 1.9 m): igl
    finds the goal camera (the raw observation matched with the goal photo, PnP on its own depth), drives there
    and stops within the 1 m success radius (measured: 44 steps, SPL 1.0, goal XY error 1 cm)."""
    import iglnav_geo.localize.stopper  # noqa: F401
    from iglnav_geo.pipelines.episodes import generate
    from iglnav_geo.pipelines.navigate_eval import evaluate

    p = tmp_path / "a11n.json.gz"
    generate("builtin:apartment-11", "freeview-narrow", 12, 1000, str(p))
    res = evaluate(str(p), "igl", str(tmp_path / "igl"), limit=1, plots=False)
    row = res["episodes"][0]
    assert row["error"] is None, row.get("traceback")
    assert row["difficulty"] == "easy"
    assert row["success"] == 1.0 and row["distance_to_goal"] < 1.0, row
    assert row["spl"] > 0.5 and row["steps"] < 150
    assert row["agent"]["goal_localized"] and row["goal_localization_error"]["xy_m"] < 0.3


@pytest.mark.slow
def test_igl_localizes_the_goal_from_a_render_where_it_never_stood(tmp_path):
    """Tuning apartment 7, free-view wide, seed 7, episode 1 (medium): the stopper renders the agent's map at a pose
    the agent never stood at (a weak observation PnP's, or a coarse candidate's), fires, and the fine stage
    localizes the goal from there (a coarse candidate's pose or a weak observation PnP's, whichever fires first).
    Observation fixes are switched off (``obs_min_inliers`` out of reach): with the observation matcher (SIFT at
    one angular resolution) the raw observation alone finds this goal first, and this test is about the render
    path."""
    import iglnav_geo.localize.stopper  # noqa: F401
    from iglnav_geo.pipelines.navigate_eval import evaluate
    from iglnav_geo.sim.episodes import EpisodeSet, generate_episodes, save_episodes
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene

    es = generate_episodes(load_scene("builtin:apartment-7"), get_protocol("freeview-wide"), 8, 7,
                           scene_id="builtin:apartment-7")
    p = tmp_path / "a7w.json.gz"
    save_episodes(p, EpisodeSet([e for e in es.episodes if e.episode_id == "1"], es.meta))
    row = evaluate(str(p), "igl", str(tmp_path / "igl"), plots=False,
                   agent_options={"obs_min_inliers": 10 ** 6})["episodes"][0]
    assert row["error"] is None, row.get("traceback")
    a = row["agent"]
    assert a["goal_source"] == "fine", a["goal_source"]
    assert any(d["fire"] and d["at"] in ("candidate", "hypothesis") for d in a["stopper_decisions"])
    assert row["goal_localization_error"]["position_m"] < 0.10, row["goal_localization_error"]
    assert row["success"] == 1.0 and row["spl"] > 0.5, row

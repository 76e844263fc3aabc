"""igl's goal-fix checks (a goal camera estimate must be upright - roll within max_roll_deg, image y down - and
at a plausible height above the floor; off for hand-held replays: the goal estimator's), its own tracking when
frames carry no pose, and how its sensing feeds the goal estimator and the coarse search."""
from __future__ import annotations

import math

import numpy as np
import pytest

from iglnav_geo.geometry.se3 import make_pose, so3_exp


def _camera(yaw: float, pitch: float, roll: float, z: float) -> np.ndarray:
    """OpenCV camera (x right, y down, z forward) at height z, looking along yaw, tilted up by pitch, rolled."""
    f = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), math.sin(pitch)])
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    R = np.stack([r, d, f], 1)
    R = R @ so3_exp(np.array([0.0, 0.0, roll]))
    return make_pose(R, [1.0, 2.0, z])


def _goal():
    from types import SimpleNamespace

    return SimpleNamespace(rgb=np.zeros((8, 8, 3), np.uint8), camera=None, episode_id="0")


@pytest.fixture
def agent():
    """The goal estimator (its plausibility check) of igl's default config."""
    from iglnav_geo.navigate.goal import GoalEstimator
    from iglnav_geo.navigate.igl import IglConfig

    return GoalEstimator(IglConfig(), _goal())


def test_upright_goal_cameras_at_free_view_heights_are_plausible(agent):
    for pitch in (-40, 0, 40):
        for h in (0.5, 1.25, 2.0):
            assert agent.plausible(_camera(0.7, math.radians(pitch), 0.0, h), floor_z=0.0), (pitch, h)
    assert agent.plausible(_camera(0.7, 0.0, math.radians(15), 1.0), floor_z=0.0)


def test_rolled_upside_down_or_misplaced_estimates_are_rejected(agent):
    assert not agent.plausible(_camera(0.7, 0.0, math.radians(30), 1.0), floor_z=0.0)
    assert not agent.plausible(_camera(0.7, 0.0, math.pi, 1.0), floor_z=0.0)      # upside down
    assert not agent.plausible(_camera(0.7, 0.0, 0.0, 3.5), floor_z=0.0)          # above the ceiling
    assert not agent.plausible(_camera(0.7, 0.0, 0.0, -0.3), floor_z=0.0)         # under the floor
    assert agent.plausible(_camera(0.7, 0.0, 0.0, 0.7), floor_z=-0.5)            # the floor's own height
    T = _camera(0.7, 0.0, 0.0, 1.0)
    T[0, 3] = np.nan
    assert not agent.plausible(T, floor_z=0.0)


def test_hand_held_replays_switch_the_checks_off():
    from iglnav_geo.navigate.goal import GoalEstimator
    from iglnav_geo.navigate.igl import IglConfig

    a = GoalEstimator(IglConfig(goal_height_range_m=None, max_roll_deg=None), _goal())
    assert a.plausible(_camera(0.7, 0.0, math.radians(60), 5.0), floor_z=0.0)


def test_unposed_frames_are_tracked_by_odometry_in_an_upright_world():
    """agent_pose "none": the frames carry no pose; igl tracks itself (kiss-icp, the commanded action as prior) in
    a world whose origin is its start, upright at the camera height. 12 steps of the look-around and a few metres
    of driving: the tracked motion agrees with the simulator's within 5 cm / 2 deg (relative to the start)."""
    from dataclasses import replace

    from iglnav_geo.navigate.agents import EpisodeGoal, Observation
    from iglnav_geo.navigate.igl import make_explore
    from iglnav_geo.sim.episodes import generate_episodes
    from iglnav_geo.sim.motion import Simulator
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene

    pr = get_protocol("freeview-wide")
    scene = load_scene("builtin:apartment-7")
    ep = generate_episodes(scene, pr, 1, seed=3, scene_id="builtin:apartment-7").episodes[0]
    sim = Simulator(scene, pr, seed=0)
    agent = make_explore(pr)
    agent.reset(EpisodeGoal(rgb=np.zeros((8, 8, 3), np.uint8), camera=None, protocol=pr))
    frame = sim.reset(ep.start_position, ep.start_yaw)
    for k in range(16):
        a = agent.act(Observation(frame=replace(frame, T_world_cam=None), step=k))
        frame = sim.step(a).frame
    agent.act(Observation(frame=replace(frame, T_world_cam=None), step=16))  # the agent's pose at the truth's time
    assert agent.track_status
    st = sim.state
    c, s_ = math.cos(ep.start_yaw), math.sin(ep.start_yaw)
    d = np.asarray(st.position[:2]) - np.asarray(ep.start_position[:2])
    rel_true = np.array([c * d[0] + s_ * d[1], -s_ * d[0] + c * d[1]])  # in the start's heading frame
    yaw_true = (st.yaw - ep.start_yaw + math.pi) % (2 * math.pi) - math.pi
    assert np.linalg.norm(rel_true) > 0.2 or abs(yaw_true) > 0.2  # it moved
    assert np.linalg.norm(agent.navigator.xy - rel_true) < 0.05, (agent.navigator.xy, rel_true)
    dyaw = (agent.navigator.yaw - yaw_true + math.pi) % (2 * math.pi) - math.pi
    assert abs(math.degrees(dyaw)) < 2.0
    est = agent._T0 @ agent._tracker.T
    assert abs(est[2, 3] - pr.camera_height_m) < 0.05  # stays at the camera height: the world is upright


def test_coarse_candidates_are_verified_by_the_stopper_at_their_own_poses():
    """After a coarse search igl renders the map at the best verify_candidates candidates' poses (not the agent's):
    the first one that fires (and is not where a fix was given up) goes to the fine stage from its pose."""
    from types import SimpleNamespace

    from iglnav_geo.navigate.goal import GoalEstimator
    from iglnav_geo.navigate.igl import IglConfig

    a = GoalEstimator(IglConfig(verify_candidates=2), _goal())
    cands = [SimpleNamespace(T_world_cam=_camera(0.0, 0.0, 0.0, 1.0 + 0.1 * k)) for k in range(3)]
    not_blocked = lambda xy, goals_only=False: False  # noqa: E731  (no map yet: nothing given up)
    checked, fined = [], []
    a.stopper = lambda T, step, at="agent": checked.append((round(float(T[2, 3]), 2), at)) or len(checked) == 2
    a.fine = lambda inits, floor_z, step: fined.append(round(float(inits[0][2, 3]), 2)) or True
    assert a.verify_candidates(cands, 0.0, 0, not_blocked)
    assert checked == [(1.0, "candidate"), (1.1, "candidate")] and fined == [1.1]
    checked.clear(), fined.clear()
    a.config.verify_candidates = 1
    assert not a.verify_candidates(cands, 0.0, 0, not_blocked) and fined == []  # only the best: it does not fire


def test_the_stopper_renders_at_the_agent_pose_only_without_the_camera_image_or_when_asked():
    """Default (stopper_every None): no render at the agent's own pose while the camera image is matched with the
    goal photo (obs_pnp), one every 4 steps without it; an explicit rate wins; candidates are not verified."""
    from types import SimpleNamespace

    from iglnav_geo.navigate.igl import IglAgent, IglConfig
    from iglnav_geo.sim.protocols import get_protocol

    assert IglConfig().verify_candidates == 0
    for options, want in (({}, []), ({"obs_pnp": False}, [0, 4, 8]), ({"stopper_every": 3}, [0, 3, 6, 9])):
        a = IglAgent(get_protocol("freeview-wide"), map_every=10 ** 6, obs_pnp_every=10 ** 6, **options)
        a.reset(SimpleNamespace(rgb=np.zeros((8, 8, 3), np.uint8), camera=None, episode_id="0"))
        a.map = a.estimator.map = type("M", (), {"__len__": lambda self: 1, "integrate": lambda self, frame: None})()
        a._search_due = lambda: False  # no coarse search
        seen = []
        a.estimator.stopper = lambda T, step, at="agent": seen.append((a.steps, at)) and False
        a.estimator.observe = lambda frame, floor_z, step: (None, 0)
        a.navigator.observe = lambda frame, collided=False: None
        a._decide = lambda nav: "turn_left"
        frame = SimpleNamespace(T_world_cam=_camera(0.0, 0.0, 0.0, 1.25))
        for _ in range(10):
            a.act(SimpleNamespace(frame=frame, collided=False))
        assert seen == [(k, "agent") for k in want], (options, seen)


def _obs_agent(**options):
    """igl with no map stages, the stopper and fine stage replaced by recorders, and one scripted observation PnP
    (pose, PnP inliers) per obs_pnp step."""
    from types import SimpleNamespace

    from iglnav_geo.navigate.igl import IglAgent
    from iglnav_geo.sim.protocols import get_protocol

    a = IglAgent(get_protocol("freeview-wide"), map_every=10 ** 6, stopper_every=10 ** 6, obs_pnp_every=1,
                 **options)
    a.reset(SimpleNamespace(rgb=np.zeros((8, 8, 3), np.uint8), camera=None, episode_id="0"))
    a.map = a.estimator.map = None  # no map, no rendering at the agent pose: only the observation's poses
    a.steps = 1
    rec = SimpleNamespace(stopper=[], fine=[], fires=set(), localizes=None, pnp=[])
    est = a.estimator
    est.stopper = lambda T, step, at="agent": rec.stopper.append((round(float(T[0, 3]), 2), at)) or \
        round(float(T[0, 3]), 2) in rec.fires
    est.fine = lambda inits, floor_z, step: rec.fine.append(round(float(inits[0][0, 3]), 2)) or rec.localizes
    est.observe = lambda frame, floor_z, step: rec.pnp.pop(0)
    a.navigator.observe = lambda frame, collided=False: None
    a.navigator.is_blocked = lambda xy, goals_only=False: False  # no map yet: nothing given up
    a._decide = lambda nav: "turn_left"
    frame = SimpleNamespace(T_world_cam=_camera(0.0, 0.0, 0.0, 1.25))
    return a, rec, lambda: a.act(SimpleNamespace(frame=frame, collided=False))


def _at(x: float) -> np.ndarray:
    T = _camera(0.3, -0.4, 0.0, 0.7)
    T[0, 3] = x
    return T


def test_a_weak_observation_pnp_is_a_pose_to_render_at_not_a_fix():
    """A PnP with fewer than obs_min_inliers is no goal fix; the stopper renders the map at it (the goal camera's
    own height and pitch); a firing render goes to the fine stage from that pose, and when the fine stage does not
    localize the PnP pose becomes a tentative fix. Poses within hypothesis_spacing_m of a tried one are skipped."""
    a, rec, step = _obs_agent()
    rec.pnp = [(_at(1.0), 15), (_at(1.2), 14), (_at(3.0), 13), (None, 0)]
    rec.fires = {3.0}
    step()
    assert rec.stopper == [(1.0, "hypothesis")] and rec.fine == [] and a.goal_xy is None
    step()  # 0.2 m from a tried pose: not rendered again
    assert len(rec.stopper) == 1
    step()  # fires: the fine stage from it; it does not localize, so the PnP pose is a tentative fix
    assert rec.stopper[-1] == (3.0, "hypothesis") and rec.fine == [3.0]
    assert a.goal_xy is not None and a.goal_xy[0] == pytest.approx(3.0) and not a.goal_confirmed
    b, rec_b, step_b = _obs_agent(obs_hypothesis_inliers=0)
    rec_b.pnp = [(_at(1.0), 15)]
    step_b()
    assert rec_b.stopper == [] and b.goal_xy is None  # off: a weak PnP is ignored, as before


def test_a_tentative_observation_fix_is_confirmed_by_a_render_at_its_pose():
    """A fix with obs_min_inliers..obs_confirm_inliers PnP inliers is tentative (checked at its spot before STOP);
    the stopper firing at the fix's own pose confirms it at once. A strong fix needs no render."""
    a, rec, step = _obs_agent()
    rec.pnp = [(_at(2.0), 24), (_at(2.5), 26), (_at(4.0), 40)]
    step()
    assert rec.stopper == [(2.0, "observation")] and not a.goal_confirmed
    rec.fires = {2.5}
    step()
    assert rec.stopper[-1] == (2.5, "observation") and a.goal_confirmed and a.goal_xy[0] == pytest.approx(2.5)
    step()
    assert len(rec.stopper) == 2 and a.goal_confirmed and a.goal_xy[0] == pytest.approx(4.0)


def _coarse_agent(xys, sa, **options):
    """igl whose coarse search returns candidates at ``xys`` (best first) over the S_a grid ``sa`` (10 x 10 cells
    of 1 m from the world origin); the navigator's path lengths are straight lines and nothing is given up yet."""
    from types import SimpleNamespace

    from iglnav_geo.navigate.igl import IglAgent
    from iglnav_geo.sim.protocols import get_protocol

    from iglnav_geo.navigate.igl import make_frontier

    frontier = options.pop("frontier", False)  # the frontier agent: the same search, nothing to confirm a visit
    if not frontier:
        options.setdefault("coarse_view", False)  # the frustum kernel's S_a (the view search: test_nav_view.py)
    a = (make_frontier if frontier else IglAgent)(get_protocol("freeview-wide"), obs_pnp=False, **options)
    a.reset(SimpleNamespace(rgb=np.zeros((8, 8, 3), np.uint8), camera=None, episode_id="0"))
    cands = [SimpleNamespace(x=x, y=y, yaw=0.0, T_world_cam=np.eye(4)) for x, y in xys]
    res = SimpleNamespace(bev_score=np.asarray(sa, float), candidates=cands, T_align=np.eye(4),
                          bev_origin=np.zeros(3), cell_size=1.0)
    a.search._coarse = SimpleNamespace(search=lambda emb, goal: res)
    a.map = SimpleNamespace(embedding=lambda: None)
    nav = a.navigator
    given_up = []
    nav.is_blocked = lambda xy, goals_only=False: any(np.allclose(xy, g) for g in given_up)
    nav.nearest_of = lambda pts: int(np.argmin(np.linalg.norm(np.asarray(pts) - nav.xy, axis=1))) if len(pts) \
        else None
    nav.xy = np.array([0.5, 0.5])
    return a, given_up


def test_the_best_candidates_are_visited_nearest_first_when_none_survives_sigma_a():
    """No candidate stands sigma_a above the mean S_a (a flat score): with visit_candidates 2 the two best are S_a
    targets in turn, the nearer first; a given-up one is not visited again; the third best never is."""
    xys = [(8.5, 8.5), (2.5, 0.5), (1.5, 0.5)]
    a, given_up = _coarse_agent(xys, np.full((10, 10), 0.5), visit_candidates=2)
    a._search(0.0)
    assert np.allclose(a.target.xy, [2.5, 0.5]) and len(a.search.visit_pool) == 1
    given_up.append(a.target.xy)
    a.target = a.search.next_visit(a.navigator, a.steps)
    assert np.allclose(a.target.xy, [8.5, 8.5]) and not a.search.visit_pool
    a._search(0.0)                         # the same candidates again: the given-up one is skipped
    assert np.allclose(a.target.xy, [8.5, 8.5]) and not a.search.visit_pool
    for off in ({"visit_candidates": 0}, {"visit_candidates": 2, "frontier": True}):  # off; frontier: no stopper
        a, _ = _coarse_agent(xys, np.full((10, 10), 0.5), **off)    # S_a targets only above sigma_a
        a._search(0.0)
        assert a.target is None and a.best_guess.tolist() == [8.5, 8.5]


def test_a_candidate_above_sigma_a_wins_and_a_look_around_is_not_cut_short():
    """The paper's rule: the best candidate standing sigma_a above the mean S_a is the target, nearest or not;
    a search while the agent looks around at its target keeps that target."""
    sa = np.full((10, 10), 0.5)
    sa[8, 8] = 1.0                              # one peak: z = 9.9 there, -0.1 elsewhere
    xys = [(1.5, 0.5), (8.5, 8.5)]
    a, _ = _coarse_agent(xys, sa, visit_candidates=2)
    a._search(0.0)
    assert np.allclose(a.target.xy, [8.5, 8.5]) and not a.search.visit_pool
    a, _ = _coarse_agent(xys, np.full((10, 10), 0.5), visit_candidates=2)
    a._search(0.0)
    first = a.target
    a.look_since = 3                            # arrived: looking around there
    a.navigator.xy = np.array([8.5, 8.0])       # a new search would now pick the other candidate first
    a._search(0.0)
    assert a.target is first


def test_the_best_candidates_become_the_frontier_prior_when_none_survives_sigma_a():
    """No candidate above sigma_a: the best frontier_prior_top candidates not given up lean exploration towards
    them (the navigator's frontier_prior, weight frontier_prior_weight); weight 0 leaves the nearest frontier."""
    xys = [(8.5, 8.5), (2.5, 0.5), (1.5, 0.5), (4.5, 4.5)]
    a, given_up = _coarse_agent(xys, np.full((10, 10), 0.5), frontier_prior_top=3)
    given_up.append(np.array([2.5, 0.5]))
    a._search(0.0)
    nav = a.navigator
    assert a.target is None and nav.frontier_prior_weight == a.config.frontier_prior_weight > 0
    assert nav.frontier_prior.tolist() == [[8.5, 8.5], [1.5, 0.5], [4.5, 4.5]]
    b, _ = _coarse_agent(xys, np.full((10, 10), 0.5), frontier_prior_weight=0.0)
    b._search(0.0)
    assert b.navigator.frontier_prior is None and b.navigator.frontier_prior_weight == 0.0

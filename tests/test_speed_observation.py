"""The observation matcher's own putative matching (navigate/goal.py ``_ObservationPairs``) against the project's
matchers (localize/matching.py, the reference): the same matches, bit for bit, on the agent's rendered views of a
goal, and an observation seen again is served from the pair cache, never a changed one."""
from __future__ import annotations

import math

import numpy as np
import pytest


@pytest.fixture(scope="module")
def views():
    """An apartment goal photo (60 deg, 384x288) and six agent views (320x240, HFOV 120) 0.4-2 m behind it,
    facing it within 25 deg, plus one from elsewhere."""
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.geometry.icosphere import rotation_from_pitch_yaw
    from iglnav_geo.geometry.se3 import make_pose
    from iglnav_geo.sim.navigable import build_navgrid
    from iglnav_geo.sim.scenes import load_scene
    from iglnav_geo.sim.sensor import Sensor

    sc = load_scene("builtin:apartment-2")
    grid = build_navgrid(sc, 0.1, 1.5)
    rng = np.random.default_rng(5)
    comp = grid.largest_component()
    cam_g, cam_a = Camera.from_hfov(384, 288, math.radians(60)), Camera.from_hfov(320, 240, math.radians(120))
    sg, sa = Sensor(sc, cam_g), Sensor(sc, cam_a)
    for _ in range(50):
        p = grid.sample_navigable(rng, comp)
        yaw = rng.uniform(-math.pi, math.pi)
        Tg = make_pose(rotation_from_pitch_yaw(0.0, yaw), [p[0], p[1], grid.floor_z + 1.3])
        goal, gd = sg.render(Tg)
        if (gd > 0).mean() < 0.95:
            continue
        fwd = np.array([math.cos(yaw), math.sin(yaw)])
        out = []
        for d in (0.4, 0.8, 1.2, 1.6, 2.0, 1.0):
            q = p - d * fwd + rng.normal(0, 0.1, 2)
            if grid.is_navigable(q):
                y = yaw + rng.uniform(-0.45, 0.45)
                out.append(sa.render(make_pose(rotation_from_pitch_yaw(0.0, y), [q[0], q[1], grid.floor_z + 1.25]))[0])
        if len(out) >= 4:
            q = grid.sample_navigable(rng, comp)
            out.append(sa.render(make_pose(rotation_from_pitch_yaw(0.0, -yaw), [q[0], q[1], grid.floor_z + 1.25]))[0])
            return goal, float(cam_g.fx), out, float(cam_a.fx)
    pytest.skip("no open goal view in the apartment")


@pytest.mark.parametrize("kind", ["sift", "orb"])
def test_the_observation_matcher_matches_as_the_reference_bit_for_bit(views, kind):
    from iglnav_geo.localize.matching import ResolutionMatcher, make_matcher
    from iglnav_geo.navigate.goal import observation_matcher

    goal, fx_g, obs, fx_a = views
    fast = observation_matcher(kind, 1.5)
    ref = ResolutionMatcher(make_matcher(kind, n_features=3000, cache_side="b"), scale=1.5)
    matched = 0
    for o in obs:
        m, r = fast.match(o, fx_a, goal, fx_g), ref.match(o, fx_a, goal, fx_g)
        assert len(r) > 0
        for a, b in ((m.uv_a, r.uv_a), (m.uv_b, r.uv_b), (m.distance, r.distance), (m.inliers, r.inliers)):
            assert a.dtype == b.dtype and np.array_equal(a, b)
        matched += r.n_inliers >= 20
    assert matched >= 2  # the views that see the goal give real matches, not only empty sets


def test_an_observation_seen_again_is_not_matched_again(views, monkeypatch):
    from iglnav_geo.localize.matching import SiftMatcher
    from iglnav_geo.navigate.goal import observation_matcher

    goal, fx_g, obs, fx_a = views
    calls = []
    detect = SiftMatcher._detect
    monkeypatch.setattr(SiftMatcher, "_detect", lambda self, g, m: calls.append(g.shape) or detect(self, g, m))
    fast = observation_matcher("sift", 1.5)
    first = fast.match(obs[0], fx_a, goal, fx_g)
    assert len(calls) == 2 and first.info["pair_cached"] is False  # the observation and the goal photo
    again = fast.match(obs[0].copy(), fx_a, goal, fx_g)
    assert len(calls) == 2 and again.info["pair_cached"] is True
    assert np.array_equal(again.uv_a, first.uv_a) and np.array_equal(again.inliers, first.inliers)
    again.uv_a[:] = -1.0  # a caller's edit does not reach the cache
    changed = obs[0].copy()
    changed[100:140, 150:200] = 255 - changed[100:140, 150:200]
    fast.match(changed, fx_a, goal, fx_g)
    assert len(calls) == 3  # a changed observation is detected again (the goal photo's features stay cached)
    assert np.array_equal(fast.match(obs[0], fx_a, goal, fx_g).uv_a, first.uv_a)
    for o in obs[1:]:  # more observations than the cache holds push the oldest out
        fast.match(o, fx_a, goal, fx_g)
    n = len(calls)
    fast.match(obs[0], fx_a, goal, fx_g)
    assert len(calls) == n + 1


def test_an_unknown_observation_matcher_is_refused():
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.navigate.goal import observation_matcher

    with pytest.raises(ConfigError, match="unknown matcher"):
        observation_matcher("surf")


def test_the_sift_contrast_knob_reaches_the_detector(views, monkeypatch):
    """``sift_contrast`` (and an agent config's ``obs_sift_contrast``) sets the observation SIFT's contrast
    threshold: a higher one keeps fewer observation keypoints; None is :data:`OBS_SIFT_CONTRAST`."""
    import types

    import iglnav_geo.navigate.goal as goal_mod
    from iglnav_geo.navigate.goal import GoalEstimator, observation_matcher

    goal, fx_g, obs, fx_a = views
    assert observation_matcher().inner.contrast_threshold == goal_mod.OBS_SIFT_CONTRAST == 0.02
    n = {c: observation_matcher("sift", 1.5, sift_contrast=c).match(obs[0], fx_a, goal, fx_g).info["keypoints_a"]
         for c in (0.02, 0.04)}
    assert n[0.04] < 0.8 * n[0.02], n
    monkeypatch.setattr(goal_mod, "OBS_SIFT_CONTRAST", 0.03)
    assert observation_matcher().inner.contrast_threshold == 0.03
    assert observation_matcher("orb").inner.name == "orb"  # ORB has no contrast threshold: unchanged
    cfg = types.SimpleNamespace(obs_matcher="sift", obs_match_scale=1.5, obs_min_inliers=20, obs_hypothesis_inliers=12,
                                obs_sift_contrast=0.035, max_roll_deg=None, goal_height_range_m=None)
    goal_img = types.SimpleNamespace(rgb=goal, depth=None, camera=None, hfov_hint=None, name="g")
    est = GoalEstimator(cfg, goal_img)
    monkeypatch.setattr(goal_mod, "pnp_from_observation", lambda m, f, g, least: (None, {"inliers": 0}))
    est.observe(None, 0.0, 0)
    assert est._matcher.inner.contrast_threshold == 0.035

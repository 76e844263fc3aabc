"""The observation-vs-goal matcher (SIFT at one angular resolution): pixel coordinates come back in each image's
own pixels, and it finds narrow-FOV goal cameras from the agent's wide, low-resolution views that ORB at the
photos' own resolutions does not. And the dense check of a goal fix (the map's render at it against the whole goal
photo), which refuses the fixes a repeated texture gives."""
from __future__ import annotations

import math

import numpy as np
import pytest


def _photo(size=(240, 320)):
    from iglnav_geo.sim.textures import photo_crop

    img = photo_crop(np.random.default_rng(3), size, frac=(0.6, 0.9))
    if img is None:
        pytest.skip("no photographs in the installed packages")
    return img


def test_coordinates_come_back_in_each_images_own_pixels():
    """Image b is image a at 3x the focal length (a 3x upscale): every inlier's b pixel is 3x its a pixel (pixel
    centres at integers), within a pixel at b's resolution."""
    import cv2

    from iglnav_geo.localize.matching import ResolutionMatcher, SiftMatcher

    a = _photo()
    b = cv2.resize(a, (a.shape[1] * 3, a.shape[0] * 3), interpolation=cv2.INTER_CUBIC)
    m = ResolutionMatcher(SiftMatcher(), scale=1.5).match(a, 100.0, b, 300.0)
    assert m.n_inliers >= 50, m.info
    err = np.linalg.norm(m.uv_b[m.inliers] - (3 * (m.uv_a[m.inliers] + 0.5) - 0.5), axis=1)
    assert np.median(err) < 1.0 and np.percentile(err, 90) < 2.5, np.percentile(err, [50, 90])
    assert m.info["scale_a"] == 1.5 and m.info["scale_b"] == pytest.approx(0.5)


def test_the_goal_photos_features_are_detected_once_and_match_the_same():
    """The observation matcher keeps the goal photo's features (image b) across observations; the matches are
    those of a matcher that detects both images every time."""
    import cv2

    from iglnav_geo.localize.matching import ResolutionMatcher, SiftMatcher
    from iglnav_geo.navigate.goal import observation_matcher

    goal = _photo((288, 384))
    obs = [cv2.resize(goal, (160, 120), interpolation=cv2.INTER_AREA), cv2.resize(goal[20:, 30:], (150, 110))]
    cached, plain = observation_matcher(), ResolutionMatcher(SiftMatcher(), scale=1.5)
    for k, o in enumerate(obs):
        m, ref = cached.match(o, 100.0, goal, 240.0), plain.match(o, 100.0, goal, 240.0)
        assert m.info["features_b_cached"] == (k > 0)
        assert np.array_equal(m.uv_a, ref.uv_a) and np.array_equal(m.uv_b, ref.uv_b)
        assert np.array_equal(m.inliers, ref.inliers) and m.n_inliers >= 20, m.info


def test_bad_scale_is_refused():
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.localize.matching import ResolutionMatcher, SiftMatcher

    with pytest.raises(ConfigError):
        ResolutionMatcher(SiftMatcher(), scale=0.0)


def test_narrow_goal_cameras_are_found_from_the_agents_wide_views():
    """Tuning apartment 7, free-view narrow, seed 7 (goal fx 277-430 px, the agent's 92): the agent 0.5-1 m behind
    six goal cameras, facing the same way. ORB on the photos as they are verified 15-20 matches and no PnP
    (measured: none of 6); the observation matcher localized all six within 5 cm (1 cm for five)."""
    from iglnav_geo.localize.matching import OrbMatcher
    from iglnav_geo.localize.types import GoalImage
    from iglnav_geo.navigate.goal import observation_matcher, pnp_from_observation
    from iglnav_geo.sim.episodes import generate_episodes
    from iglnav_geo.sim.motion import Simulator, camera_pose
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene
    from iglnav_geo.sim.sensor import render_rgbd

    class NativeOrb:  # ORB on both photos at their own resolutions
        def match(self, a, fx_a, b, fx_b):
            return OrbMatcher().match(a, b)

    scene = load_scene("builtin:apartment-7")
    pr = get_protocol("freeview-narrow")
    eps = {e.episode_id: e for e in generate_episodes(scene, pr, 8, 7, scene_id="builtin:apartment-7").episodes}
    sim = Simulator(scene, pr)
    views = [("0", 0.5), ("1", 0.5), ("1", 1.0), ("2", 1.0), ("5", 0.5), ("6", 0.5)]
    found = {"native": 0, "observation": 0}
    for eid, back in views:
        gc = eps[eid].goal_camera
        Tg = np.asarray(gc.T_world_cam)
        rgb, _ = render_rgbd(scene, gc.camera, Tg, pr.max_depth_m)
        goal = GoalImage(rgb=rgb, depth=None, camera=gc.camera, name=eid)
        fwd = Tg[:2, 2] / np.linalg.norm(Tg[:2, 2])
        xy = Tg[:2, 3] - back * fwd
        assert sim.grid.is_navigable(xy)
        frame = sim.sensor.frame(camera_pose(np.array([xy[0], xy[1], sim.grid.floor_z]),
                                             math.atan2(fwd[1], fwd[0]), pr.camera_height_m))
        for name, matcher in (("native", NativeOrb()), ("observation", observation_matcher())):
            T, entry = pnp_from_observation(matcher, frame, goal, 20)
            if T is not None and np.linalg.norm(T[:3, 3] - Tg[:3, 3]) < 0.1:
                found[name] += 1
    assert found["observation"] >= 5, found
    assert found["native"] <= 1, found


def _two_rooms():
    """Room corner A at the origin and B 5 m along x: B's wall x=0 carries A's texture (a photo repeated on
    another wall), its floor and other wall their own."""
    from iglnav_geo.gaussians.types import Gaussians
    from tests._synthetic_room import corner_room

    a = corner_room(0)
    copy = corner_room(0, origin=(5.0, 0.0, 0.0))
    other = corner_room(1, origin=(5.0, 0.0, 0.0))
    n = len(a) // 3  # floor, wall x=0, wall y=0 (corner_room's order)
    sh = np.concatenate([np.asarray(other.sh)[:n], np.asarray(copy.sh)[n:2 * n], np.asarray(other.sh)[2 * n:]])
    b = Gaussians(np.asarray(copy.means), np.asarray(copy.quats), np.asarray(copy.scales),
                  np.asarray(copy.opacities), sh)
    cat = lambda f: np.concatenate([np.asarray(getattr(a, f)), np.asarray(getattr(b, f))])  # noqa: E731
    return a, Gaussians(cat("means"), cat("quats"), cat("scales"), cat("opacities"), cat("sh"))


def test_dense_agreement_tells_the_goal_from_a_copy_of_its_texture():
    """The goal photo sees room A's corner; the map holds A and B (B repeats A's x=0 wall). At the true pose the
    render agrees with the whole photo; at the same pose in B (what a PnP on the repeated wall gives) only the
    copied wall does, below igl's fix_min_ncc (measured: 0.74 against 0.28)."""
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.localize.stopper import dense_agreement
    from iglnav_geo.localize.types import GoalImage
    from iglnav_geo.navigate.igl import IglConfig
    from tests._synthetic_room import looking_into, render_goal

    room_a, both = _two_rooms()
    cam = Camera.from_hfov(320, 240, math.radians(70))
    T = looking_into()
    rgb, _ = render_goal(room_a, cam, T)
    goal = GoalImage(rgb=rgb, depth=None, camera=cam, name="corner")
    at_truth = dense_agreement(both, goal, T)
    T_copy = T.copy()
    T_copy[0, 3] += 5.0
    at_copy = dense_agreement(both, goal, T_copy)
    assert at_truth["coverage"] > 0.9 and at_copy["coverage"] > 0.9
    assert at_truth["ncc"] > 0.6, at_truth
    assert at_copy["ncc"] < IglConfig().fix_min_ncc, at_copy
    empty = dense_agreement(both, goal, _away())
    assert empty["ncc"] is None and empty["coverage"] < 0.01


def _away():
    """A pose 50 m away, looking at nothing."""
    T = np.eye(4)
    T[:3, 3] = [50.0, 50.0, 50.0]
    return T


def test_igl_refuses_a_fix_at_the_copy_and_keeps_the_true_one():
    """The goal estimator's fix check on the two-room map: the fix at the copy is refused (and a later one within
    0.5 m of it without rendering again until disagree_memory_steps have passed, then checked on the map as it is
    and refused again), the true one kept; every check is in igl's report's ``fix_checks``."""
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.navigate.igl import IglAgent
    from iglnav_geo.sim.protocols import get_protocol
    from tests._synthetic_room import looking_into, render_goal

    room_a, both = _two_rooms()

    class _Map:  # the agent's map as the fix check sees it
        def __len__(self):
            return len(both)

        def gaussians(self):
            return both

    cam = Camera.from_hfov(320, 240, math.radians(70))
    T = looking_into()
    rgb, _ = render_goal(room_a, cam, T)
    agent = IglAgent(get_protocol("freeview-wide"))
    agent.reset(type("Goal", (), {"rgb": rgb, "camera": cam, "episode_id": "corner"})())
    agent.map = agent.estimator.map = _Map()
    est = agent.estimator
    agrees = lambda T_: est.check(T_, "observation", agent.steps).ok  # noqa: E731
    T_copy = T.copy()
    T_copy[0, 3] += 5.0
    assert not agrees(T_copy)
    T_next = T_copy.copy()
    T_next[1, 3] += 0.3
    assert not agrees(T_next)
    fix = est.checked_fix(T, "observation", agent.steps)
    assert fix is not None
    checks = agent.report()["fix_checks"]
    assert [c["ok"] for c in checks] == [False, True]  # the second refusal rendered nothing
    assert checks[0]["ncc"] < agent.config.fix_min_ncc <= checks[1]["ncc"]
    agent._set_fix(fix)  # the fix keeps the score of the check that let it through
    assert agent.goal_ncc == pytest.approx(checks[1]["ncc"], abs=1e-3)
    assert agent.report()["goal_ncc"] == agent.goal_ncc
    agent.steps += agent.config.disagree_memory_steps - 1
    assert not agrees(T_next) and len(agent.report()["fix_checks"]) == 2  # still refused
    agent.steps += 1
    assert not agrees(T_next)  # the memory has passed: rendered and judged again
    checks = agent.report()["fix_checks"]
    assert [c["ok"] for c in checks] == [False, True, False] and checks[2]["ncc"] < agent.config.fix_min_ncc
    agent.config.disagree_memory_steps = None  # no memory limit: a refused spot stays refused
    agent.steps += 1000
    assert not agrees(T_next) and len(agent.report()["fix_checks"]) == 3

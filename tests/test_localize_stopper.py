"""The rendering-based stopper: fires on an in-view goal, stays silent on a view from another
room and where the map covers nothing; the in-view truth used to calibrate tau."""
from __future__ import annotations

import math

import pytest

from _synthetic_room import corner_room, looking_into, render_goal


@pytest.fixture(scope="module")
def two_rooms():
    from iglnav_geo.gaussians.types import concat
    from iglnav_geo.geometry.camera import Camera

    far = (20.0, 0.0, 0.0)
    g = concat([corner_room(0), corner_room(5, origin=far)])
    cam = Camera.from_hfov(320, 240, math.radians(70))
    T_goal = looking_into()
    rgb, depth = render_goal(g, cam, T_goal)
    return g, cam, T_goal, rgb, depth, far


def test_stopper_fires_in_view_and_is_silent_in_another_room(two_rooms):
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.stopper import Stopper
    from iglnav_geo.localize.types import GoalImage

    g, cam, T_goal, rgb, _, far = two_rooms
    st = Stopper(g)
    goal = GoalImage(rgb, None, cam)
    near = T_goal @ se3.se3_exp([0.25, -0.1, 0.2, 0.0, math.radians(12), 0.0])   # 33 cm, 12 deg off the goal
    d_in = st.check(goal, near)
    assert d_in.fire and d_in.inliers > 4 * st.config.tau, d_in
    # the pose check: nearly every inlier agrees on one goal camera, 33.6 cm and 12 deg from the agent's
    pose = d_in.info["pose"]
    assert pose["inliers"] >= 0.9 * d_in.inliers, pose
    assert abs(pose["distance_m"] - 0.336) < 0.02 and abs(pose["turn_deg"] - 12.0) < 0.5, pose
    other = looking_into(origin=far)                                               # the same view of room B
    d_out = st.check(goal, other)
    assert not d_out.fire and d_out.inliers <= st.config.tau, d_out
    away = T_goal @ se3.se3_exp([0, 0, 0, 0, math.pi, 0])                           # facing away: nothing mapped
    d_away = st.check(goal, away)
    assert not d_away.fire and d_away.inliers == 0
    # the unknown-intrinsics path renders with the hint's field of view
    d_hint = st.check(GoalImage(rgb, None, None, math.radians(70)), near)
    assert d_hint.fire and not d_hint.info["camera_known"]


def test_stopper_pose_check_rejects_inliers_of_no_one_pose(two_rooms, monkeypatch):
    """40 F-matrix "inliers" that pair random goal pixels with random rendered pixels (what repeated textures
    give on a view facing away): more than tau, but no goal-camera pose explains more than a few, so the stopper
    stays silent; with the pose check off (min_pose_inliers 0) the same matches fire."""
    import numpy as np

    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.matching import Matches
    from iglnav_geo.localize.stopper import Stopper, StopperConfig
    from iglnav_geo.localize.types import GoalImage

    g, cam, T_goal, rgb, _, _ = two_rooms
    rng = np.random.default_rng(3)
    n = 40
    fake = Matches(rng.uniform([20, 20], [300, 220], (n, 2)), rng.uniform([20, 20], [300, 220], (n, 2)),
                   np.ones(n, bool), np.zeros(n))
    near = T_goal @ se3.se3_exp([0.25, -0.1, 0.2, 0.0, math.radians(12), 0.0])
    goal = GoalImage(rgb, None, cam)
    for min_pose, fires in ((12, False), (0, True)):
        st = Stopper(g, StopperConfig(min_pose_inliers=min_pose))
        monkeypatch.setattr(st.matcher, "match", lambda *a, **k: fake)
        d = st.check(goal, near)
        assert d.inliers == n > st.config.tau and d.info["pose"]["inliers"] < 10, d.info["pose"]
        assert d.fire is fires


def test_stopper_config_rejects_bad_pose_check():
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.localize.stopper import StopperConfig

    for bad in ({"min_pose_inliers": -1}, {"pose_px": 0.0}, {"max_distance_m": 0.0}):
        with pytest.raises(ConfigError):
            StopperConfig(**bad).validate()


def test_goal_in_view_truth(two_rooms):
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.stopper import goal_in_view

    _, cam, T_goal, _, depth, far = two_rooms
    ok, d, ov = goal_in_view(T_goal, T_goal, depth, cam, cam)
    assert ok and d == 0.0 and ov > 0.99
    ok, d, ov = goal_in_view(T_goal, T_goal @ se3.se3_exp([0, 0, 0, 0, math.pi, 0]), depth, cam, cam)
    assert not ok and ov == 0.0
    ok, d, _ = goal_in_view(T_goal, looking_into(origin=far), depth, cam, cam)
    assert not ok and d > 19.0


def test_stopper_tau_sweep_and_choice():
    from iglnav_geo.pipelines.calibrate_stopper import choose_tau, evaluate, sweep

    rows = ([{"inliers": v, "in_view": True, "seconds": 0.1} for v in (40, 60, 80, 15)]
            + [{"inliers": v, "in_view": False, "seconds": 0.1} for v in (0, 5, 12, 30)])
    tab = sweep(rows, range(0, 90))
    t = choose_tau(tab, min_precision=0.9)
    assert t["tau"] == 30 and t["precision"] == 1.0 and t["recall"] == 0.75
    e = evaluate(rows, 30)
    assert e["samples"] == 8 and e["in_view"] == 4 and e["fires"] == 3


def test_calibrate_pools_every_scene_and_protocol(tmp_path, monkeypatch):
    """calibrate() writes one episode file per (scene, protocol), passes the map options on, pools the rows and
    picks tau on the pool (stopper_samples stubbed: the real one builds maps)."""
    import iglnav_geo.pipelines.calibrate_stopper as cs

    seen = []

    def fake_samples(path, map_options=None):
        seen.append((path.split("/")[-1], map_options))
        return [{"inliers": v, "in_view": v > 25, "seconds": 0.1} for v in (10, 20, 30, 40)]

    monkeypatch.setattr(cs, "stopper_samples", fake_samples)
    out = cs.calibrate(["builtin:apartment-3"], ["freeview-narrow", "freeview-wide"], 3, 0, str(tmp_path),
                       {"stride": 2})
    assert [s[0] for s in seen] == ["apartment-3_freeview-narrow.json.gz", "apartment-3_freeview-wide.json.gz"]
    assert all(s[1] == {"stride": 2} for s in seen) and all((tmp_path / s[0]).is_file() for s in seen)
    assert len(out["rows"]) == 8 and {r["protocol"] for r in out["rows"]} == {"freeview-narrow", "freeview-wide"}
    assert out["chosen"]["tau"] == 20 and out["chosen"]["precision"] == 1.0 and out["chosen"]["recall"] == 1.0

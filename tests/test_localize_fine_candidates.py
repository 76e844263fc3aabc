"""The fine stage from coarse candidates (localize_candidates: each candidate registered to the map first, then
itself; the first localized answer ends it) and the rematch's rule that a twice-found matching pose stands when
the dense stage only disagrees by the pairs' residual."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from _synthetic_room import corner_room, looking_into, render_goal
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.localize.candidates import CandidateConfig, localize_candidates
from iglnav_geo.localize.types import FineResult, GoalImage


class _Recorder:
    """A localizer that records its starts and localizes only from the start ``good`` (by identity)."""

    def __init__(self, g, good=None):
        self.g, self.config, self.good, self.starts = g, SimpleNamespace(seed=0), good, []

    def localize(self, goal, T0):
        self.starts.append(np.asarray(T0))
        ok = self.good is not None and np.allclose(T0, self.good, atol=1e-9)
        return FineResult("localized" if ok else "not_localized", np.asarray(T0), 0.5 if ok else 0.0,
                          "" if ok else "test", [], 0.01)


def test_candidates_are_registered_first_and_the_first_localized_ends_the_search():
    g = corner_room(0)
    cam = Camera.from_hfov(320, 240, math.radians(70))
    T = looking_into()
    rgb, depth = render_goal(g, cam, T)
    goal = GoalImage(rgb, depth, cam, name="g")
    away = se3.look_at([30.0, 30.0, 1.0], [31.0, 30.0, 1.0])          # nothing of the map in view
    near = T @ se3.se3_exp(np.array([0.125, -0.075, 0.05, 0.05, -0.075, 0.04]))   # 15 cm / 5.6 deg off
    rec = _Recorder(g, good=near)
    res, tried = localize_candidates(rec, goal, [away, near, away], CandidateConfig(geometry=True))
    assert res.localized and [t["candidate"] for t in tried] == [0, 1, 1]
    assert [t["start"] for t in tried] == ["candidate", "registered", "candidate"]
    assert not tried[0]["registration"]["used"] and "too few points" in tried[0]["registration"]["reason"]
    reg = tried[1]["registration"]
    assert reg["used"] and reg["fitness"] > 0.5
    dt, dr = se3.pose_error(rec.starts[1], T)                        # the registered start: near the truth
    assert dt < 0.01 and math.degrees(dr) < 0.5, (dt, math.degrees(dr))
    # without depth (or with geometry off, the default) each candidate is its own only start; max_candidates
    # bounds the search
    for g_in, cfg in ((GoalImage(rgb, None, cam), CandidateConfig(geometry=True, max_candidates=2)),
                      (goal, CandidateConfig(max_candidates=2))):
        rec = _Recorder(g)
        res, tried = localize_candidates(rec, g_in, [away, near, away], cfg)
        assert not res.localized and [t["start"] for t in tried] == ["candidate", "candidate"]
    assert localize_candidates(rec, goal, [], CandidateConfig()) == (None, [])


def test_rematch_keeps_the_matching_pose_only_for_a_mild_disagreement():
    from iglnav_geo.localize.fine import FineConfig, FineLocalizer, LoopState

    loc = FineLocalizer(corner_room(0), FineConfig())
    st = LoopState(np.eye(4), None, False, rematched=True)

    def dense(moved_m, moved_deg, pair_res):
        return SimpleNamespace(moved_m=moved_m, moved_deg=moved_deg, pair_median_residual_m=pair_res)

    assert loc._matching_stands(st, dense(0.045, 1.5, 0.053))          # TUM 0..179 free-view frame 4
    assert not loc._matching_stands(st, dense(0.20, 1.5, 0.053))       # moved further than icp.max_move_m
    assert not loc._matching_stands(st, dense(0.045, 7.0, 0.053))      # turned more than icp.max_move_deg
    assert not loc._matching_stands(st, dense(0.045, 1.5, 0.02))       # another gate failed (overlap)
    assert not loc._matching_stands(LoopState(np.eye(4), None, False), dense(0.045, 1.5, 0.053))   # no rematch
    off = FineLocalizer(corner_room(0), FineConfig(rematch_keeps_matching=False))
    assert not off._matching_stands(st, dense(0.045, 1.5, 0.053))

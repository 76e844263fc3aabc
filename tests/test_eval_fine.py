"""eval-localization stages fine / full: the seeded --init perturbation, the summary keys with
failures counted as failures, and the full stage falling through coarse candidates to one that localizes."""
from __future__ import annotations

import math

import numpy as np
import pytest

from _synthetic_room import corner_room, looking_into, render_goal


def test_parse_init_and_seeded_perturbation_bounds():
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.geometry import se3
    from iglnav_geo.pipelines.eval_fine import goal_rng, parse_init, perturb

    assert parse_init("perturb:0.5m,20deg") == (0.5, 20.0)
    assert parse_init(None) is None and parse_init("coarse") is None
    for bad in ("perturb:0.5,20", "jitter:1m,2deg", "perturb:m,deg"):
        with pytest.raises(ConfigError):
            parse_init(bad)
    T = looking_into()
    errs = [se3.pose_error(perturb(T, 0.5, 20.0, goal_rng(0, f"g{i}")), T) for i in range(200)]
    t = np.array([e[0] for e in errs])
    r = np.degrees([e[1] for e in errs])
    assert t.max() <= 0.5 + 1e-9 and r.max() <= 20.0 + 1e-6 and t.min() < 0.05 and t.max() > 0.45
    np.testing.assert_array_equal(perturb(T, 0.5, 20.0, goal_rng(3, "x")), perturb(T, 0.5, 20.0, goal_rng(3, "x")))


def test_fine_report_keys_and_failures():
    from iglnav_geo.pipelines.eval_fine import FINE_KEYS, fine_report

    rows = [{"status": "localized", "translation_cm": 1.0, "rotation_deg": 0.2, "seconds": 2.0,
             "baseline": {"status": "localized", "translation_cm": 3.0, "rotation_deg": 1.0, "seconds": 1.0}},
            {"status": "localized", "translation_cm": 4.0, "rotation_deg": 3.0, "seconds": 4.0,
             "baseline": {"status": "not_localized", "translation_cm": None, "rotation_deg": None, "seconds": 1.0}},
            {"status": "not_localized", "translation_cm": None, "rotation_deg": None, "seconds": 6.0,
             "baseline": {"status": "localized", "translation_cm": 1.5, "rotation_deg": 0.5, "seconds": 1.0}}]
    rep = fine_report(rows)
    assert tuple(rep["summary"]) == FINE_KEYS and tuple(rep["baseline"]) == FINE_KEYS
    s, b = rep["summary"], rep["baseline"]
    assert s["goals"] == 3 and s["median_translation_cm"] == 4.0 and s["median_rotation_deg"] == 3.0
    assert s["recall_2cm_2deg"] == pytest.approx(1 / 3) and s["recall_5cm_5deg"] == pytest.approx(2 / 3)
    assert s["seconds_per_goal"] == 4.0
    assert b["median_translation_cm"] == 3.0 and b["recall_2cm_2deg"] == pytest.approx(1 / 3)
    assert rep["summary_extra"]["localized_fraction"] == pytest.approx(2 / 3)


class _Coarse:
    """A coarse localizer whose frustum kernel and view search give fixed candidates (and count their calls)."""

    def __init__(self, frustum, view):
        from types import SimpleNamespace

        self.config = SimpleNamespace(view=SimpleNamespace(enabled=True))
        self.lists, self.calls = {"frustum": frustum, "view": view}, []

    def _result(self, name):
        from types import SimpleNamespace

        self.calls.append(name)
        return SimpleNamespace(candidates=[SimpleNamespace(T_world_cam=T) for T in self.lists[name]], seconds=0.01)

    def search(self, embedding, goal, gaussians=None):
        assert gaussians is None
        return self._result("frustum")

    def view_search(self, embedding, goal, gaussians):
        return self._result("view")


def test_full_stage_falls_through_coarse_candidates_and_searches():
    """With goal depth: the frustum kernel's candidates first; when each fails the view search's, skipping a
    start tried already; the first localized one answers."""
    import iglnav_geo.pipelines.eval_localization as ev
    from iglnav_geo.geometry import se3
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.localize.types import GoalImage
    from iglnav_geo.pipelines.eval_fine import full_stage

    g = corner_room(0)
    cam = Camera.from_hfov(320, 240, math.radians(70))
    T = looking_into()
    rgb, depth = render_goal(g, cam, T)
    wrong = se3.look_at([30.0, 30.0, 1.0], [31.0, 30.0, 1.0])          # looks at nothing the map holds
    wrong2 = se3.look_at([-30.0, 30.0, 1.0], [-31.0, 30.0, 1.0])
    near = T @ se3.se3_exp([0.08, -0.04, 0.05, 0.02, 0.03, -0.02])
    opts = {"fine": {"matching": {"match_width": 320}}}
    goal = GoalImage(rgb, depth, cam, name="g")
    for frustum, view, want in (([wrong, near], [wrong], (["frustum"], ["not_localized", "localized"])),
                                ([wrong], [wrong, wrong2, near], (["frustum", "view"],
                                                                  ["not_localized", "not_localized", "localized"]))):
        ctx = ev.MapContext(None, {}, "synthetic", [])
        ctx._gaussians = g
        ctx.cache["coarse"] = fake = _Coarse(frustum, view)
        out = full_stage(ctx, goal, T, opts)
        assert fake.calls == want[0]
        assert [t["status"] for t in out["coarse_candidates_tried"]] == want[1]
        assert [t["search"] for t in out["coarse_candidates_tried"]][-1] == want[0][-1]
        assert out["status"] == "localized" and out["translation_cm"] < 0.5 and out["rotation_deg"] < 0.2
        assert out["init_translation_cm"] == pytest.approx(100 * se3.pose_error(near, T)[0], abs=1e-6)
        assert len(out["candidates"]) == len(frustum) and len(out["coarse_searches"]) == len(want[0])


def test_searches_order_follows_the_goal_depth():
    """Depth: frustum kernel then view search; no depth: the view search then the frustum kernel; without the
    map's Gaussians the frustum kernel alone; the other search off: the first alone."""
    from types import SimpleNamespace

    from iglnav_geo.localize.candidates import CandidateConfig, localize_searches, searches_for
    from iglnav_geo.localize.types import FineResult, GoalImage

    fake = _Coarse([np.eye(4)], [np.eye(4)])
    rgb = np.zeros((4, 4, 3), np.uint8)
    with_d, no_d = GoalImage(rgb, np.ones((4, 4), np.float32)), GoalImage(rgb, None)
    assert [n for n, _ in searches_for(fake, {}, with_d, lambda: 1)] == ["frustum", "view"]
    assert [n for n, _ in searches_for(fake, {}, no_d, lambda: 1)] == ["view", "frustum"]
    assert [n for n, _ in searches_for(fake, {}, GoalImage(rgb, np.zeros((4, 4), np.float32)), 1)] == ["view",
                                                                                                     "frustum"]
    assert [n for n, _ in searches_for(fake, {}, with_d, None)] == ["frustum"]
    fails = SimpleNamespace(localize=lambda goal, T0: FineResult("not_localized", T0, 0.0, "x", [], 0.0))
    out = localize_searches(fails, with_d, searches_for(fake, {}, with_d, 1), CandidateConfig())
    # both searches ran; the view search's candidate is the frustum kernel's (the same start): not tried again
    assert [n for n, _ in out.runs] == ["frustum", "view"] and len(out.tried) == 1 and not out.best.localized
    out = localize_searches(fails, with_d, searches_for(fake, {}, with_d, 1), CandidateConfig(other_search=False))
    assert [n for n, _ in out.runs] == ["frustum"]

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


def test_full_stage_falls_through_coarse_candidates(monkeypatch):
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
    near = T @ se3.se3_exp([0.08, -0.04, 0.05, 0.02, 0.03, -0.02])
    import iglnav_geo.pipelines.eval_fine as ef

    monkeypatch.setattr(ef, "coarse_stage", lambda ctx, goal, T_true, options: {
        "T_world_cam": wrong, "candidates": [wrong, near], "status": "ok", "seconds": 0.01})
    ctx = ev.MapContext(None, {}, "synthetic", [])
    ctx._gaussians = g
    out = full_stage(ctx, GoalImage(rgb, depth, cam, name="g"), T, {"fine": {"matching": {"match_width": 320}}})
    assert [t["status"] for t in out["coarse_candidates_tried"]] == ["not_localized", "localized"]
    assert out["status"] == "localized" and out["translation_cm"] < 0.5 and out["rotation_deg"] < 0.2

"""eval-localization --init stopper: the recorded firings replayed under another rule (a cap on the fine-stage
runs, an inlier gate), and the attempt records a gate reads (free-view simulator goals)."""
from __future__ import annotations

import pytest


def _att(inl, status, t=None, r=None, d=2.0):
    return {"inliers": inl, "status": status, "translation_cm": t, "rotation_deg": r, "fired_at_m": d,
            "cpu_seconds": 1.0}


def test_replay_stops_at_the_first_localized_firing_and_caps_the_runs():
    from iglnav_geo.pipelines.eval_fine import replay_firings

    atts = [_att(21, "not_localized"), _att(22, "not_localized"), _att(21, "not_localized"),
            _att(40, "localized", 1.0, 0.2)]
    three = replay_firings(atts, 3)
    assert three["fired"] and not three["ok"] and len(three["used"]) == 3 and not three["first_ok"]
    six = replay_firings(atts, 6)
    assert six["ok"] and len(six["used"]) == 4 and not six["wrong"]
    # a gate on the stopper's inliers skips the weak firings: the fine stage runs once, at the good one
    gated = replay_firings(atts, 3, gate=lambda a: a["inliers"] > 22)
    assert gated["ok"] and gated["first_ok"] and len(gated["used"]) == 1
    # nothing passes the gate: the stopper counts as silent
    assert not replay_firings(atts, 3, gate=lambda a: a["inliers"] > 50)["fired"]


def test_replay_counts_a_localized_pose_outside_the_bounds_as_wrong():
    from iglnav_geo.pipelines.eval_fine import replay_firings

    out = replay_firings([_att(30, "localized", 25.0, 1.0)], 3)
    assert out["fired"] and not out["ok"] and out["wrong"]
    edge = replay_firings([_att(30, "localized", 10.0, 5.0)], 3)   # the bounds are inclusive
    assert edge["ok"] and not edge["wrong"]


def test_attempt_records_keep_only_the_first_iterations_scalars():
    import numpy as np

    from iglnav_geo.pipelines.eval_fine import _scalars

    rec = {"iteration": 0, "matches": 377, "verified": 70, "mode": "3d-3d", "retry_views": None,
           "T": np.eye(4), "inlier_masks": [np.ones(3, bool)], "step_m": 0.5}
    out = _scalars(rec)
    assert out == {"iteration": 0, "matches": 377, "verified": 70, "mode": "3d-3d", "retry_views": None,
                   "step_m": pytest.approx(0.5)}
    assert _scalars(None) == {}


def test_stopper_stage_passes_tau_and_walk_options_and_caps_the_firings(monkeypatch):
    import math

    import numpy as np

    import iglnav_geo.pipelines.eval_fine as ef

    seen = {}

    def walk(sim, ep, goal, g, stopper_options=None, **kw):
        seen["stopper"], seen["walk"] = stopper_options, kw
        for k in range(5):
            yield np.eye(4), {"checks": k + 1, "fired_at_m": 3.0 - 0.5 * k, "inliers": 23, "seconds": 0.0}

    def run_fine(g, goal, T, T_true, options):
        return {"status": "not_localized", "reason": "too few", "translation_cm": math.inf,
                "rotation_deg": math.inf, "localize_seconds": 0.1, "localize_cpu_seconds": 0.1,
                "init_translation_cm": 300.0, "init_rotation_deg": 90.0,
                "iterations": [{"matches": 10, "verified": 2, "T": np.eye(4)}]}

    monkeypatch.setattr(ef, "stopper_walk", walk)
    monkeypatch.setattr(ef, "_run_fine", run_fine)

    class Ctx:
        cache = {"episodes": {"g": {"sim": None, "episode": None}}}

        def gaussians(self):
            return None

    class Goal:
        name = "g"

    out = ef.stopper_stage(Ctx(), Goal(), np.eye(4), {"stopper": {"tau": 22}, "stopper_attempts": 2,
                                                      "stopper_yaws": 8, "stopper_step_m": 0.25})
    assert seen["stopper"] == {"tau": 22} and seen["walk"] == {"yaws": 8, "step_m": 0.25}
    atts = out["stopper"]["attempts"]
    assert len(atts) == 2 and out["status"] == "not_localized"
    assert atts[0]["first_iteration"] == {"matches": 10, "verified": 2}
    assert atts[1]["init_rotation_deg"] == 90.0

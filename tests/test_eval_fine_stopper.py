"""eval-localization --init stopper: parsing, the error without episodes, and the summary's
stopper-fired figures (recall at 10 cm / 5 deg over the goals where the stopper fired, first firing alone)."""
from __future__ import annotations

import pytest


def test_parse_init_accepts_stopper_and_perturb():
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.pipelines.eval_fine import parse_init

    assert parse_init("stopper") == "stopper"
    assert parse_init("perturb:0.5m,20deg") == (0.5, 20.0)
    assert parse_init("coarse") is None
    with pytest.raises(ConfigError, match="stopper"):
        parse_init("walk")


def test_init_stopper_without_episodes_is_a_config_error():
    import numpy as np

    from iglnav_geo.errors import ConfigError
    from iglnav_geo.pipelines.eval_fine import fine_stage

    class Ctx:
        cache: dict = {}

    class Goal:
        name = "frame-000001"

    with pytest.raises(ConfigError, match="episodes"):
        fine_stage(Ctx(), Goal(), np.eye(4), {"init": "stopper"})


def test_summary_counts_stopper_firings_and_scores_the_fired_goals():
    from iglnav_geo.pipelines.eval_fine import fine_report

    def row(status, t, r, attempts, first=None):
        return {"status": status, "translation_cm": t, "rotation_deg": r, "localize_seconds": 1.0,
                "localize_cpu_seconds": 0.5, "baseline": {},
                "stopper": {"attempts": [{}] * attempts, "fired_at_m": 2.0,
                            "first_attempt": first or {"status": status, "translation_cm": t, "rotation_deg": r}}}

    rows = [row("localized", 2.0, 0.3, 1),
            row("localized", 4.0, 1.0, 2, {"status": "not_localized", "translation_cm": None, "rotation_deg": None}),
            row("localized", 30.0, 2.0, 1),        # localized but wrong: counts against the recall
            {"status": "stopper_silent", "translation_cm": None, "rotation_deg": None, "baseline": {},
             "localize_seconds": 0.0, "stopper": {"attempts": []}}]
    ex = fine_report(rows)["summary_extra"]
    assert ex["stopper_fired"] == 3 and ex["stopper_silent"] == 1
    assert ex["recall_10cm_5deg_stopper_fired"] == pytest.approx(2 / 3)
    assert ex["recall_10cm_5deg_first_firing"] == pytest.approx(1 / 3)
    assert ex["recall_10cm_5deg_all"] == pytest.approx(2 / 4)
    assert ex["wrong_but_localized"] == 1

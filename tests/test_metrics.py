"""Hand-computed metric cases (NRNS: 1 m Euclidean in the ground plane, no STOP; Habitat: geodesic, STOP)."""
from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.metrics import SPL, DistanceToGoal, EpisodeOutcome, Success, aggregate, evaluate, measures_for, spl
from iglnav_geo.sim.protocols import difficulty_of, get_protocol, path_type_of


def outcome(final, goal=(0.0, 0.0, 0.0), p=5.0, l=4.0, stop=False, geo=None):
    return EpisodeOutcome(np.array(final, float), np.array(goal, float), p, l, stop, geodesic_to_goal=geo)


def test_nrns_success_is_euclidean_in_the_ground_plane_without_stop():
    m = measures_for(get_protocol("nrns"))
    # 0.6 m and 0.6 m off in x, y -> 0.8485 m; height is ignored
    r = evaluate(outcome([0.6, 0.6, 1.7], p=5.0, l=4.0, stop=False), m)
    assert r["distance_to_goal"] == pytest.approx(0.848528, abs=1e-6)
    assert r["success"] == 1.0
    assert r["spl"] == pytest.approx(4.0 / 5.0)
    r = evaluate(outcome([0.8, 0.7, 0.0]), m)  # 1.063 m
    assert r["success"] == 0.0 and r["spl"] == 0.0


def test_habitat_needs_stop_and_uses_geodesic_distance():
    m = measures_for(get_protocol("habitat"))
    geo = lambda xy: 1.5 * float(np.linalg.norm(xy))  # noqa: E731  a detour factor of 1.5
    r = evaluate(outcome([0.6, 0.0, 0.0], p=3.0, l=6.0, stop=True, geo=geo), m)
    assert r["distance_to_goal"] == pytest.approx(0.9) and r["success"] == 1.0
    assert r["spl"] == pytest.approx(1.0)  # p < l
    assert evaluate(outcome([0.6, 0.0, 0.0], stop=False, geo=geo), m)["success"] == 0.0
    assert evaluate(outcome([0.7, 0.0, 0.0], stop=True, geo=geo), m)["success"] == 0.0  # 1.05 m geodesic
    m2 = measures_for(get_protocol("habitat", success_distance=0.2))
    assert evaluate(outcome([0.1, 0.0, 0.0], stop=True, geo=geo), m2)["success"] == 1.0
    assert evaluate(outcome([0.2, 0.0, 0.0], stop=True, geo=geo), m2)["success"] == 0.0


def test_spl_formula():
    assert spl(1, 4.0, 8.0) == 0.5
    assert spl(1, 4.0, 2.0) == 1.0
    assert spl(0, 4.0, 4.0) == 0.0
    with pytest.raises(ValueError, match="need"):
        evaluate(outcome([0, 0, 0]), [SPL()])  # SPL without Success/DistanceToGoal
    r = evaluate(outcome([0, 0, 0]), [SPL(), Success(1.0), DistanceToGoal()])  # any order
    assert r["spl"] == pytest.approx(0.8)


def test_aggregate_by_difficulty_path_type_and_fov():
    rows = [dict(success=1, spl=0.5, distance_to_goal=0.5, difficulty="easy", path_type="straight", fov_split="narrow"),
            dict(success=0, spl=0.0, distance_to_goal=3.0, difficulty="easy", path_type="curved", fov_split="narrow"),
            dict(success=1, spl=1.0, distance_to_goal=0.2, difficulty="hard", path_type="curved", fov_split="wide")]
    s = aggregate(rows)
    assert s["episodes"] == 3 and s["success_rate"] == pytest.approx(2 / 3) and s["spl"] == pytest.approx(0.5)
    assert s["by_difficulty"]["easy"] == {"episodes": 2, "success_rate": 0.5, "spl": 0.25, "distance_to_goal": 1.75}
    assert s["by_difficulty"]["medium"]["episodes"] == 0 and s["by_difficulty"]["medium"]["spl"] is None
    assert s["by_path_type"]["curved"]["spl"] == pytest.approx(0.5)
    assert set(s["by_fov"]) == {"narrow", "wide"} and s["by_fov"]["wide"]["success_rate"] == 1.0


def test_difficulty_and_path_type_rules():
    assert difficulty_of(1.4) is None and difficulty_of(1.5) == "easy" and difficulty_of(2.99) == "easy"
    assert difficulty_of(3.0) == "medium" and difficulty_of(5.0) == "hard" and difficulty_of(10.0) is None
    assert path_type_of(3.5, 3.0, np.radians(30)) == "straight"  # ratio 1.167
    assert path_type_of(3.7, 3.0, np.radians(30)) == "curved"  # ratio 1.233
    assert path_type_of(3.1, 3.0, np.radians(36)) == "curved"
    assert path_type_of(3.1, 3.0, np.radians(-35)) == "straight"

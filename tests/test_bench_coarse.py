"""``iglnav bench coarse``'s no-depth row: the floor plan as coloured Gaussians, the photo rendered at the goal's
pose and found by the view search (a small plan, one repetition)."""
from __future__ import annotations

import numpy as np

from iglnav_geo.localize import coarse as co
from iglnav_geo.pipelines import bench_coarse as bc


def test_plan_gaussians_colour_every_occupied_cell():
    emb = bc.floor_plan(extent=6.0)
    g = bc.plan_gaussians(emb)
    assert len(g) == int((emb["counts"] > 0).sum())
    rgb = 0.5 + 0.28209479177387814 * np.asarray(g.sh)[:, 0]
    assert rgb.min() >= 0.05 - 1e-5 and rgb.max() <= 0.95 + 1e-5 and rgb.std(0).min() > 0.05


def test_view_row_finds_the_goal_without_depth():
    emb = bc.floor_plan(extent=8.0)
    T, _ = bc._free_pose(emb, np.random.default_rng(1), 1)
    row = bc._view_rows(co, emb, T, level=1, reps=1)
    assert row["view_no_depth_top1_position_error_m"] <= 1.0
    assert row["view_no_depth_top1_direction_error_deg"] <= 30.0
    assert row["view_no_depth_search_seconds_median"] > 0 and row["view_no_depth_lattice_positions"] > 10


def test_goal_set_rows_compare_the_depth_and_no_depth_searches_on_the_same_goals():
    emb = bc.floor_plan(extent=8.0)
    rows = bc._goal_set_rows(co, emb, level=1, n_goals=3)
    assert rows["goal_set_goals"] == 3 and rows["goal_set_no_depth_lattice_build_seconds"] > 0
    for kind in ("depth", "no_depth"):
        assert 0 <= rows[f"goal_set_{kind}_top1_within_1m"] <= rows[f"goal_set_{kind}_top5_within_1m"] <= 1
        assert rows[f"goal_set_{kind}_search_seconds_median"] > 0
    # the rendered photo is found without depth: at least 1 of 3 goals within 1 m among the top 5 (measured: 1 of
    # 3 with the 0.5 m lattice, 2 of 3 with 0.7 m; every cell of the plan its own random colour, which the 32-pixel
    # photo averages away: not what the view search is tuned for, see docs/tuning.md)
    assert rows["goal_set_no_depth_top5_within_1m"] >= 1 / 3 - 1e-9

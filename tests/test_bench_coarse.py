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

"""The eval-localization harness: frame split with exclude windows, the stage registry, errors and summary keys."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from iglnav_geo.errors import ConfigError
from iglnav_geo.pipelines import eval_localization as ev


def test_split_frames_keeps_each_goals_window_out_of_its_map():
    maps, per_goal = ev.split_frames(300, "0:300:3", "5:300:20", 10)
    assert len(maps) == 100 and sorted(per_goal) == list(range(5, 300, 20))
    for g, idx in per_goal.items():
        assert idx and all(abs(i - g) > 10 for i in idx) and set(idx) <= set(maps)
        assert len(idx) == 100 - sum(abs(i - g) <= 10 for i in maps)
    with pytest.raises(ConfigError):
        ev.split_frames(30, "0:30:3", "5:30:20", 40)
    with pytest.raises(ConfigError):
        ev.split_frames(30, "0:30:3", "50:60", 2)


def test_pose_errors_and_summary_keys():
    T = np.eye(4)
    U = np.eye(4)
    U[:3, 3] = [0.6, 0.8, 0.0]
    c, s = math.cos(math.radians(40)), math.sin(math.radians(40))
    U[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    pe, de = ev.pose_errors(U, T)
    assert pe == pytest.approx(1.0) and de == pytest.approx(40.0)
    rows = [{**ev.score_goal({"T_world_cam": U, "candidates": [U, T]}, T), "seconds": 1.0},
            {**ev.score_goal({"T_world_cam": None}, T), "seconds": 3.0}]
    s = ev.summarize(rows)
    assert tuple(s) == ev.SUMMARY_KEYS
    assert s["goals"] == 2 and s["recall_1m"] == 0.5 and s["recall_1m_30deg"] == 0.0
    assert s["top5_recall_1m"] == 0.5 and s["seconds_per_goal"] == 2.0


@pytest.mark.shared_data
def test_registered_stage_runs_on_recorded_frames(shared_data, tmp_path):
    seen = []

    def oracle(ctx, goal, T_true, options):
        seen.append((len(ctx.map_frames), ctx.embedding["features"].shape[-1], goal.camera is not None))
        T = np.array(T_true)
        T[0, 3] += 0.5
        return {"T_world_cam": T, "status": "ok", "note": options.get("note")}

    ev.register_stage("test-oracle", oracle)
    try:
        cfg = ev.EvalConfig(map_frames="0:40:10", goal_frames="10:31:20", exclude_window=12, stage="test-oracle",
                            options={"note": "x"})
        res = ev.run_recorded(shared_data / "7scenes-redkitchen", cfg)
    finally:
        ev.STAGES.pop("test-oracle")
    assert [r["frame"] for r in res["goals"]] == [10, 30]
    assert seen == [(1, 16, True), (2, 16, True)]  # goal 10 keeps frame 30, goal 30 keeps 0 and 10
    s = res["summary"]
    assert s["goals"] == 2 and s["recall_1m"] == 1.0 and s["median_position_error_m"] == pytest.approx(0.5)
    assert res["goals"][0]["note"] == "x"
    json.dumps(res)


def test_map_cache_key_includes_reader_options(tmp_path):
    """A map cached under one registration / calibration / ground truth must not be found under another."""
    d = tmp_path / "data"
    d.mkdir()
    mc = {"voxel": 0.01}
    base = ev.map_cache_key(d, [0, 3, 6], mc, {})
    assert base == ev.map_cache_key(str(d), [0, 3, 6], dict(mc), {})  # same inputs, same file
    others = [ev.map_cache_key(d, [0, 3, 6], mc, {"registration": "sfm"}),
              ev.map_cache_key(d, [0, 3, 6], mc, {"registration": "kinectfusion"}),
              ev.map_cache_key(d, [0, 3, 6], mc, {"calibration": "c.json"}),
              ev.map_cache_key(d, [0, 3, 6], mc, {"ground_truth": "sfm"}),
              ev.map_cache_key(d, [0, 3], mc, {}), ev.map_cache_key(d, [0, 3, 6], {"voxel": 0.02}, {})]
    assert len({base, *others}) == 1 + len(others)
    # option order does not matter
    assert ev.map_cache_key(d, [0], mc, {"a": 1, "b": 2}) == ev.map_cache_key(d, [0], mc, {"b": 2, "a": 1})


@pytest.mark.shared_data
def test_run_eval_writes_into_a_new_out_folder(shared_data, tmp_path):
    """``--out NEW/R.json``: the folder is made once the work is done (R.json and R.cdf.png both land in it)."""
    from iglnav_geo.pipelines.localization_jobs import run_eval

    ev.register_stage("test-near", lambda ctx, goal, T_true, options: {"T_world_cam": np.array(T_true), "status": "ok"})
    try:
        cfg = ev.EvalConfig(map_frames="0:40:10", goal_frames="10:31:20", exclude_window=12, stage="test-near")
        out = tmp_path / "new" / "deeper" / "R.json"
        res = run_eval(str(shared_data / "7scenes-redkitchen"), None, str(out), cfg)
    finally:
        ev.STAGES.pop("test-near")
    assert json.loads(out.read_text())["summary"]["recall_1m"] == 1.0 == res["summary"]["recall_1m"]
    assert (out.parent / "R.cdf.png").is_file()
    assert sorted(p.name for p in out.parent.iterdir()) == ["R.cdf.png", "R.json"]

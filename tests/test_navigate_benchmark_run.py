"""``iglnav benchmark``: the plan (files, seeds, counts) without running, the agent_pose none rows, refusals, and a
small run whose tables are rewritten after every job (cheap agents that need no frames)."""
from __future__ import annotations

import json

import pytest

from iglnav_geo.errors import ConfigError


def test_plan_and_refusals(tmp_path):
    from iglnav_geo.pipelines.benchmark import run

    with pytest.raises(ConfigError, match="pose_none"):
        run(str(tmp_path / "b"), agents=("igl",), pose_none=("match-only",), dry_run=True)
    with pytest.raises(ConfigError, match="limit"):
        run(str(tmp_path / "b"), agents=("igl",), limit=0, dry_run=True)
    res = run(str(tmp_path / "b"), agents=("igl", "oracle"), pose_none=("igl",), n_per=3, habitat_n=2,
              scenes=("builtin:apartment-0",), dry_run=True)
    m = res["meta"]
    assert m["agents"] == ["igl", "oracle", "igl@pose-none"]
    assert [f["seed"] for f in m["files"]] == [1000, 1001, 1002]  # 1000 + 10 * scene + protocol
    assert m["episodes_planned"]["freeview"] == sum(f["episodes"] for f in m["files"][:2])
    assert all(set(f["by_difficulty"]) == {"easy", "medium", "hard"} for f in m["files"])
    assert res["jobs"] == 3 * 3 and (tmp_path / "b" / "benchmark_plan.json").is_file()
    assert all("--seed" in c for c in m["regenerate"])
    res = run(str(tmp_path / "b"), agents=("igl", "match-only"), goal_depth_agents=("igl",), n_per=3, habitat_n=0,
              scenes=("builtin:apartment-0",), dry_run=True)
    assert res["meta"]["agents"] == ["igl", "match-only", "igl@goal-depth"] and res["jobs"] == 2 * 3


def test_small_run_tables_and_cost(tmp_path):
    from iglnav_geo.pipelines.benchmark import run

    res = run(str(tmp_path / "b"), agents=("oracle", "random"), n_per=3, habitat_n=0,
              scenes=("builtin:apartment-0",), limit=2, workers=1)
    m = res["meta"]
    assert m["complete"] and len(m["files_done"]) == 2 and m["episodes_freeview"] == 4
    assert res["tables"]["freeview"]["oracle"]["narrow"]["overall"]["sr"] == 1.0
    c = res["cost"]["oracle"]
    assert c["episodes"] == 4 and c["seconds_per_episode"] > 0
    assert c["full_benchmark_cpu_hours"] > c["planned_run_cpu_hours"] > 0  # 6 episodes planned, 4 run (limit 2)
    md = (tmp_path / "b" / "benchmark.md").read_text()
    assert "| oracle | " in md and "PARTIAL" not in md
    saved = json.loads((tmp_path / "b" / "benchmark.json").read_text())
    assert saved["meta"]["episodes_run"][0]["episode_ids"] == ["0", "1"]
    lines = (tmp_path / "b" / "episodes.csv").read_text().splitlines()  # every episode of every row
    assert len(lines) == 1 + 2 * 4 and sum(ln.startswith("oracle,") for ln in lines) == 4
    assert all(ln.split(",")[5] == "1" for ln in lines if ln.startswith("oracle,"))  # the oracle succeeds

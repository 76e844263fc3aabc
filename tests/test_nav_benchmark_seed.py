"""``benchmark.run(episode_seed=)``: fresh episodes on scenes used before (the seeds of the plan move with it, the
files' episodes differ from the default seed's)."""
from __future__ import annotations

import gzip
import json

import pytest


def test_the_episode_seed_moves_every_file_seed():
    from iglnav_geo.pipelines.benchmark import plan

    assert [f["seed"] for f in plan(["a", "b"], 2, 0, episode_seed=1300)] == [1300, 1301, 1310, 1311]
    assert [f["seed"] for f in plan(["a"], 2, 1)] == [1000, 1001, 1002]


@pytest.mark.slow
def test_the_episode_seed_reaches_the_files_and_changes_the_episodes(tmp_path):
    from iglnav_geo.pipelines.benchmark import run

    goals = {}
    for base in (1000, 1300):
        res = run(str(tmp_path / str(base)), agents=("oracle",), n_per=2, habitat_n=0,
                  scenes=("builtin:apartment-0",), dry_run=True, episode_seed=base)
        m = res["meta"]
        assert [f["seed"] for f in m["files"]] == [base, base + 1]
        assert m["regenerate"][0].endswith(f"--seed {base} --out apartment-0_freeview-narrow.json.gz")
        with gzip.open(tmp_path / str(base) / "episodes" / "apartment-0_freeview-narrow.json.gz", "rt") as fh:
            goals[base] = [(e["start_position"], e["goals"]) for e in json.load(fh)["episodes"]]
    assert goals[1000] != goals[1300]

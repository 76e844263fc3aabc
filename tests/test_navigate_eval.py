"""Parallel evaluation: the same rows whatever the workers or the engine, resume, error rows, tables, bad input."""
from __future__ import annotations

import gzip
import json

import pytest

from iglnav_geo.cli import main

VOLATILE = ("seconds", "traceback")


def _clean(rows):
    return [{k: v for k, v in r.items() if k not in VOLATILE} for r in rows]


@pytest.fixture(scope="module")
def episode_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("ev")
    p = d / "e.json.gz"
    assert main(["episodes", "builtin:apartment-7", "--protocol", "freeview-wide", "--n", "4", "--seed", "2",
                 "--out", str(p)]) == 0
    with gzip.open(p) as f:
        doc = json.load(f)
    bad = json.loads(json.dumps(doc))
    bad["episodes"][1]["goals"][0]["position"] = [-50.0, -50.0, 0.0]  # unreachable: this episode raises
    q = d / "one_bad.json"
    q.write_text(json.dumps(bad))
    return p, q


def _nav(tmp, name, ep, *extra):
    rc = main(["navigate", str(ep), "--agent", "oracle", "--noise", "--seed", "5", "--out", str(tmp / name),
               "--no-plots", *extra])
    assert rc == 0
    return json.loads((tmp / name / "results.json").read_text())


def test_resume_after_a_kill(episode_file, tmp_path):
    ep, _ = episode_file
    one = _nav(tmp_path, "w1", ep)
    assert one["summary"]["episodes"] == 4 and one["summary"]["errors"] == 0
    assert one["summary"]["success_rate"] == 1.0
    # a killed run: two episodes finished, no results.json, run.json still says running
    from iglnav_geo.pipelines.navigate_eval import is_complete

    d = tmp_path / "w1"
    assert is_complete(d)
    (d / "results.json").unlink()
    (d / "run.json").write_text(json.dumps({"status": "running"}))
    for r in one["episodes"][2:]:
        (d / "episodes" / f"{r['episode_id']}.json").unlink()
    assert not is_complete(d)
    assert main(["navigate", str(ep), "--agent", "oracle", "--noise", "--seed", "5", "--out", str(d),
                 "--no-plots"]) == 2  # an earlier run is there: no silent overwrite
    again = _nav(tmp_path, "w1", ep, "--resume")
    assert again["summary"]["resumed"] == 2 and _clean(again["episodes"]) == _clean(one["episodes"])
    assert is_complete(d)
    # different seed on resume: refused
    assert main(["navigate", str(ep), "--agent", "oracle", "--seed", "6", "--noise", "--out", str(d), "--resume",
                 "--no-plots"]) == 2
    md = (d / "summary.md").read_text()
    assert "## by difficulty" in md and "## by fov split" not in md and "## by fov" in md
    s = json.loads((d / "summary.json").read_text())
    assert set(s["by_protocol"]) == {"freeview-wide"} and set(s["by_scene_source"]) == {"procedural"}
    assert set(s["by_fov"]) == {"wide"}


def test_a_raising_episode_is_an_error_row(episode_file, tmp_path):
    _, bad = episode_file
    res = _nav(tmp_path, "bad", bad)
    rows = res["episodes"]
    assert [r["error"] is not None for r in rows] == [False, True, False, False]
    assert "unreachable" in rows[1]["error"] and rows[1]["success"] is None
    assert res["summary"]["errors"] == 1 and res["summary"]["episodes"] == 4
    assert res["summary"]["success_rate"] == 1.0  # over the three that ran


def test_trajectory_plot_and_agent_report(episode_file, tmp_path):
    """The exploration agent (no goal knowledge) on one episode: a PNG with its BEV map, a report."""
    import cv2

    ep, _ = episode_file
    from iglnav_geo.pipelines.navigate_eval import evaluate

    res = evaluate(str(ep), "explore", str(tmp_path / "x"), limit=1, agent_options={"give_up_after": 45})
    row = res["episodes"][0]
    assert row["error"] is None, row.get("traceback")
    png = tmp_path / "x" / "episodes" / f"{row['episode_id']}.png"
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 100
    assert row["agent"]["median_seconds"]["step"] is not None and row["goal_localization_error"] is None
    # 24 turns of the initial look-around, then exploring (since the SCENES apartments the nearest frontier of
    # this episode lies behind the agent: up to 12 turns before the first step forward)
    assert row["steps"] == 46 and row["stop_called"]
    assert row["actions"]["move_forward"] >= 1 and row["path_length"] > 0.2


def test_bad_input_one_line(episode_file, tmp_path, capsys):
    ep, _ = episode_file
    cases = [(["--workers", "0"], "--workers"), (["--ray-address", "127.0.0.1:1"], "Ray")]
    for extra, msg in cases:
        rc = main(["navigate", str(ep), "--agent", "oracle", "--out", str(tmp_path / "b"), *extra])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and err[0].startswith("error: ") and msg in err[0], err


@pytest.mark.slow
def test_same_results_with_two_workers_and_with_ray_local(episode_file, tmp_path):
    """Slow (process start-up: ~20 s per engine on a loaded 2-core machine)."""
    ep, _ = episode_file
    one = _nav(tmp_path, "w1", ep)
    two = _nav(tmp_path, "w2", ep, "--workers", "2")
    assert _clean(one["episodes"]) == _clean(two["episodes"])  # actuation noise is seeded per episode
    pytest.importorskip("ray")
    ray = _nav(tmp_path, "ray", ep, "--ray-address", "local", "--workers", "2")
    assert ray["summary"]["engine"] == "ray" and ray["summary"]["workers"] == 2
    assert _clean(one["episodes"]) == _clean(ray["episodes"])


def test_ray_messages_are_one_sentence_cut_at_a_word():
    from iglnav_geo.pipelines.navigate_eval import _first_sentence

    e = RuntimeError("Token authentication is enabled on this client, but it has no token or the cluster has token "
                     "authentication disabled. Set RAY_AUTH_TOKEN or\n  see the docs at https://docs.ray.io/...")
    assert _first_sentence(e) == ("Token authentication is enabled on this client, but it has no token or the "
                                  "cluster has token authentication disabled")
    t = _first_sentence(RuntimeError("tokenword " * 40))
    assert t.endswith("tokenword ...") and len(t) <= 124 and "\n" not in t
    assert _first_sentence(ConnectionError()) == "ConnectionError"

"""End to end through the CLI: episodes -> navigate (oracle, random), and bad input -> one line, exit 2."""
from __future__ import annotations

import gzip
import json

import pytest

from iglnav_geo.cli import main


def _run(capsys, *args):
    rc = main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.fixture(scope="module")
def episode_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("ep") / "e.json.gz"
    assert main(["episodes", "builtin:apartment-7", "--protocol", "freeview-narrow", "--n", "6", "--seed", "1",
                 "--out", str(p)]) == 0
    return p


def test_oracle_reaches_every_goal(episode_file, tmp_path, capsys):
    rc, out, err = _run(capsys, "navigate", str(episode_file), "--agent", "oracle", "--out", str(tmp_path / "o"))
    assert rc == 0, err
    res = json.loads((tmp_path / "o" / "results.json").read_text())
    s = res["summary"]
    assert s["episodes"] == 6 and s["success_rate"] == 1.0 and s["spl"] >= 0.95
    assert set(s["by_difficulty"]) == {"easy", "medium", "hard"}
    assert all(s["by_difficulty"][d]["episodes"] == 2 for d in ("easy", "medium", "hard"))
    import re

    assert re.search(r"^\s+all\s+6\s+1\.000\s", out, re.M), out  # the table's total row: 6 episodes, SR 1.000
    assert "without actuation noise" in out and (tmp_path / "o" / "config.json").is_file()


def test_oracle_path_is_geodesic_with_a_tight_radius(episode_file, tmp_path, capsys):
    """With a 0.2 m success radius (habitat-lab's base default) the oracle must walk nearly the whole geodesic:
    SPL >= 0.95 then shows that simulator motion, navigable grid and geodesic distances agree."""
    rc, _, err = _run(capsys, "navigate", str(episode_file), "--agent", "oracle", "--out", str(tmp_path / "t"),
                      "--success-distance", "0.2")
    assert rc == 0, err
    res = json.loads((tmp_path / "t" / "results.json").read_text())
    assert res["summary"]["success_rate"] == 1.0 and res["summary"]["spl"] >= 0.95
    for e in res["episodes"]:
        assert e["path_length"] >= e["geodesic_distance"] - 0.2 - 0.15


def test_random_agent_runs_and_is_worse(episode_file, tmp_path, capsys):
    res = {}
    for agent in ("random", "oracle"):
        rc, _, err = _run(capsys, "navigate", str(episode_file), "--agent", agent, "--out", str(tmp_path / agent),
                          "--limit", "2", "--json")
        assert rc == 0, err
        res[agent] = json.loads((tmp_path / agent / "results.json").read_text())
    rnd, orc = res["random"], res["oracle"]
    assert rnd["summary"]["episodes"] == orc["summary"]["episodes"] == 2
    assert all(e["steps"] == 500 for e in rnd["episodes"])  # never stops: runs to the NRNS limit
    # worse than the oracle on the same two episodes: it ends farther from every goal, and its SPL is lower
    assert orc["summary"]["success_rate"] == 1.0 and orc["summary"]["spl"] > rnd["summary"]["spl"]
    for r, o in zip(rnd["episodes"], orc["episodes"]):
        assert r["episode_id"] == o["episode_id"] and r["distance_to_goal"] > o["distance_to_goal"]


def test_bad_inputs_give_one_line_and_exit_2(episode_file, tmp_path, capsys):
    pts = tmp_path / "points.ply"
    pts.write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                   "property float z\nend_header\n0 0 0\n")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"episodes": [{"episode_id": "0"}]}))
    with gzip.open(episode_file) as f:
        doc = json.load(f)
    doc["episodes"] = doc["episodes"][:1]
    doc["episodes"][0]["goals"][0]["position"] = [-50.0, -50.0, 0.0]  # outside the building
    unreachable = tmp_path / "unreachable.json"
    unreachable.write_text(json.dumps(doc))
    cases = [
        (["episodes", str(pts), "--out", str(tmp_path / "x.json")], "no faces"),
        (["episodes", "builtin:apartment-1", "--protocol", "pointnav", "--out", str(tmp_path / "x.json")],
         "unknown protocol"),
        (["navigate", str(bad), "--agent", "oracle", "--out", str(tmp_path / "b")], "episodes[0].scene_id"),
        (["navigate", str(unreachable), "--agent", "oracle", "--out", str(tmp_path / "u")], "unreachable"),
        (["navigate", str(episode_file), "--agent", "teleport", "--out", str(tmp_path / "u")], "unknown agent"),
    ]
    for args, msg in cases:
        rc, out, err = _run(capsys, *args)
        assert rc == 2, (args, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and msg in lines[0], err
        assert "Traceback" not in err


def test_scene_without_navigable_floor_exits_2(tmp_path, capsys):
    import numpy as np
    import open3d as o3d

    from tests._simscenes import box_room

    sc = box_room(4.0, 4.0, floor=False)
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(sc.vertices), o3d.utility.Vector3iVector(sc.triangles))
    m.vertex_colors = o3d.utility.Vector3dVector(np.full((len(sc.vertices), 3), 0.5))
    p = tmp_path / "nofloor.ply"
    o3d.io.write_triangle_mesh(str(p), m)
    rc, _, err = _run(capsys, "episodes", str(p), "--up-axis", "z", "--n", "3", "--out", str(tmp_path / "x.json"))
    assert rc == 2 and "navigable floor" in err and len(err.strip().splitlines()) == 1


def test_help_has_examples(capsys):
    for cmd in ("episodes", "navigate", "demo"):
        rc, out, _ = _run(capsys, cmd, "--help")
        assert rc == 0 and "Example: iglnav" in out


def test_the_summary_names_the_agent_pose(episode_file, tmp_path, capsys):
    rc, out, err = _run(capsys, "navigate", str(episode_file), "--agent", "random", "--limit", "1", "--no-plots",
                        "--agent-pose", "none", "--out", str(tmp_path / "n"))
    assert rc == 0, err
    assert "agent_pose none (frames reach the agent without a pose" in out
    rc, out, err = _run(capsys, "navigate", str(episode_file), "--agent", "random", "--limit", "1", "--no-plots",
                        "--out", str(tmp_path / "g"))
    assert rc == 0 and "agent_pose gt," in out


def test_ctrl_c_marks_the_run_interrupted_and_says_how_to_resume(episode_file, tmp_path, capsys, monkeypatch):
    import iglnav_geo.pipelines.navigate_eval as ne

    real = ne._map_local

    def one_then_ctrl_c(tasks, workers, threads=1):
        for row in real(tasks[:1], workers, threads):
            yield row
        raise KeyboardInterrupt

    monkeypatch.setattr(ne, "_map_local", one_then_ctrl_c)
    out = tmp_path / "r"
    args = ["navigate", str(episode_file), "--agent", "random", "--limit", "3", "--no-plots", "--out", str(out)]
    rc, _, err = _run(capsys, *args)
    assert rc == 130
    line = err.strip().splitlines()[-1]
    assert line == f"interrupted; resume with: iglnav navigate {episode_file} --agent random --limit 3 --no-plots " \
                   f"--out {out} --resume"
    run = json.loads((out / "run.json").read_text())
    assert run == {"status": "interrupted", "episodes": 3, "finished": 1}
    assert len(list((out / "episodes").glob("*.json"))) == 1
    monkeypatch.setattr(ne, "_map_local", real)
    rc, text, err = _run(capsys, *args, "--resume")
    assert rc == 0, err
    assert "1 resumed" in text and json.loads((out / "run.json").read_text())["status"] == "complete"


def test_ctrl_c_elsewhere_says_to_start_again(tmp_path, capsys, monkeypatch):
    import iglnav_geo.pipelines.map_sequence as ms
    from test_bad_input import _seven

    def ctrl_c(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(ms, "run", ctrl_c)
    seven = _seven(tmp_path / "s", n=2)
    rc, _, err = _run(capsys, "map", str(seven), "--out", str(tmp_path / "m"))
    assert rc == 130 and err.strip().splitlines()[-1] == (
        f"interrupted; nothing was finished, start again with: iglnav map {seven} --out {tmp_path / 'm'}")
    assert not (tmp_path / "m").exists()


def test_benchmark_takes_its_scenes_and_goal_depth_rows_from_the_command_line(tmp_path, capsys):
    """--scenes names the free-view files' apartments; --goal-depth-agents adds a job per file and agent (the
    AGENT@goal-depth rows). A dry run: the plan only."""
    base = ["benchmark", "--dry-run", "--json", "--n", "1", "--habitat-n", "0", "--agents", "frontier",
            "--scenes", "builtin:apartment-41"]
    rc, text, err = _run(capsys, *base, "--out", str(tmp_path / "a"))
    assert rc == 0, err
    plain = json.loads(text)
    rc, text, err = _run(capsys, *base, "--goal-depth-agents", "frontier", "--out", str(tmp_path / "b"))
    assert rc == 0, err
    depth = json.loads(text)
    files = [f["file"] for f in depth["meta"]["files"]]
    assert files and all("apartment-41" in f for f in files)
    assert depth["jobs"] == 2 * plain["jobs"] == 2 * len(files)


def test_benchmark_episode_seed_sets_the_files_seeds(tmp_path, capsys):
    """--episode-seed S: the first scene's narrow file has seed S, the wide one S + 1 (a dry run)."""
    base = ["benchmark", "--dry-run", "--json", "--n", "1", "--habitat-n", "0", "--agents", "frontier",
            "--scenes", "builtin:apartment-41"]
    seeds = {}
    for s in (1000, 4242):
        rc, text, err = _run(capsys, *base, "--episode-seed", str(s), "--out", str(tmp_path / str(s)))
        assert rc == 0, err
        seeds[s] = sorted(f["seed"] for f in json.loads(text)["meta"]["files"])
    assert seeds[4242][0] == 4242 and seeds[4242] == [v + 3242 for v in seeds[1000]], seeds

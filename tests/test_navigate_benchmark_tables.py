"""The benchmark's tables: the paper's layout per FOV split and difficulty; an episode that raised is a failure."""
from __future__ import annotations


def test_tables_count_errors_as_failures():
    from iglnav_geo.pipelines.benchmark import markdown, tables

    def row(fov, diff, success, spl, error=None):
        return {"protocol": f"freeview-{fov}", "fov_split": fov, "difficulty": diff, "scene_source": "procedural",
                "success": None if error else success, "spl": None if error else spl, "error": error}

    rows = {"igl": [row("narrow", "easy", 1.0, 0.8), row("narrow", "easy", 0.0, 0.0),
                    row("narrow", "hard", 0, 0, error="ValueError: x"), row("wide", "medium", 1.0, 0.5)]}
    t = tables(rows)
    n = t["freeview"]["igl"]["narrow"]
    assert n["easy"] == {"episodes": 2, "sr": 0.5, "spl": 0.4, "errors": 0}
    assert n["hard"]["episodes"] == 1 and n["hard"]["sr"] == 0.0 and n["hard"]["errors"] == 1
    assert abs(n["overall"]["sr"] - 1 / 3) < 1e-12 and n["overall"]["errors"] == 1
    assert t["freeview"]["igl"]["wide"]["overall"]["sr"] == 1.0
    md = markdown(t, {"episodes_freeview": 4, "episodes_habitat": 0, "agent_pose": "gt"})
    assert "| igl | 50.0 | 0.40 |" in md


REPO = __import__("pathlib").Path(__file__).resolve().parents[1]
PUBLISHED_CMD = ("iglnav benchmark --report docs/results/igl_freeview.csv --out docs/benchmarks.md "
                 "--csv docs/results/igl_freeview.csv")


def test_published_benchmarks_page_is_the_generated_one(tmp_path, monkeypatch):
    """docs/benchmarks.md and docs/results/igl_freeview.csv are what the command writes from the CSV (never typed)."""
    from iglnav_geo.pipelines.benchmark_report import run

    monkeypatch.chdir(REPO)
    md, csv_path = tmp_path / "b.md", tmp_path / "igl_freeview.csv"
    rep = run(["docs/results/igl_freeview.csv"], str(md), str(csv_path), command=PUBLISHED_CMD)
    assert md.read_text() == (REPO / "docs" / "benchmarks.md").read_text()
    assert csv_path.read_text() == (REPO / "docs" / "results" / "igl_freeview.csv").read_text()
    assert (tmp_path / "igl_freeview.provenance.json").read_text() == \
        (REPO / "docs" / "results" / "igl_freeview.provenance.json").read_text()
    p = rep["pooled"]["igl"]
    assert p["episodes"] == 97 and abs(p["sr"] - 79 / 97) < 1e-12  # 79 of the 97 episodes succeeded
    assert {s["provenance"]["commit"] for s in rep["sources"]} == {"2a627c6"}


def test_report_refuses_unusable_sources(tmp_path):
    import pytest

    from iglnav_geo.errors import ConfigError
    from iglnav_geo.pipelines.benchmark_report import run

    with pytest.raises(ConfigError, match="not found"):
        run([str(tmp_path / "nothing")], str(tmp_path / "b.md"))
    bad = tmp_path / "x.csv"
    bad.write_text("file,episode,difficulty,success,spl\napartment-1_freeview-wide,0,easy,1,0.5\n")
    with pytest.raises(ConfigError, match="agent"):
        run([str(bad)], str(tmp_path / "b.md"))
    (tmp_path / "y.csv").write_text("agent,file,episode\nigl,a,0\n")
    with pytest.raises(ConfigError, match="missing columns"):
        run([str(tmp_path / "y.csv")], str(tmp_path / "b.md"))
    rep = run([f"igl={bad}"], str(tmp_path / "b.md"))
    assert rep["tables"]["freeview"]["igl"]["wide"]["easy"] == {"episodes": 1, "sr": 1.0, "spl": 0.5, "errors": 0}


def test_report_of_a_real_navigate_run_matches_its_results(tmp_path, capsys):
    """Two short episodes through `iglnav navigate` (oracle and random), then `iglnav benchmark --report`: the
    tables and the CSV hold the numbers of results.json, and the CSV read back gives the same page."""
    import csv
    import json

    from iglnav_geo.cli import main

    ep = tmp_path / "apartment-3_freeview-wide.json.gz"
    assert main(["episodes", "builtin:apartment-3", "--protocol", "freeview-wide", "--n", "2", "--seed", "0",
                 "--out", str(ep)]) == 0
    for agent in ("oracle", "random"):
        assert main(["navigate", str(ep), "--agent", agent, "--out", str(tmp_path / "runs" / agent), "--quiet",
                     "--no-plots"]) == 0
    md, out_csv = tmp_path / "benchmarks.md", tmp_path / "eps.csv"
    capsys.readouterr()
    assert main(["benchmark", "--report", str(tmp_path / "runs"), "--out", str(md), "--csv", str(out_csv)]) == 0
    assert "Read 2 source(s), 4 episodes" in capsys.readouterr().out
    text = md.read_text()
    lines = list(csv.DictReader(out_csv.open()))
    assert len(lines) == 4
    for agent in ("oracle", "random"):
        res = json.loads((tmp_path / "runs" / agent / "results.json").read_text())
        s = res["summary"]
        mine = [r for r in lines if r["agent"] == agent]
        assert [r["episode"] for r in mine] == [e["episode_id"] for e in res["episodes"]]
        for r, e in zip(mine, res["episodes"]):
            assert int(r["success"]) == int(e["success"]) and int(r["steps"]) == e["steps"]
            assert abs(float(r["spl"]) - e["spl"]) < 1e-4
            assert abs(float(r["distance_to_goal_m"]) - e["distance_to_goal"]) < 1e-3
            assert r["fov"] == "wide" and r["file"] == "apartment-3_freeview-wide"
        row = next(ln for ln in text.splitlines() if ln.startswith(f"| {agent} | wide |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[-3] == f"{100 * s['success_rate']:.1f}" and cells[-2] == f"{s['spl']:.3f}"
        assert cells[-1] == str(s["episodes"])
    assert "| oracle | wide |" in text and "100.0" in text  # the oracle reaches both goals
    src = next(ln for ln in text.splitlines() if ln.startswith("- `") and "oracle" in ln)
    assert "(results.json, 2 episodes): " in src and "date 20" in src and "; cpu " in src  # navigate's provenance
    md2 = tmp_path / "again.md"
    assert main(["benchmark", "--report", str(out_csv), "--out", str(md2)]) == 0

    def strip(t):  # the paper-layout table (the sources list names other files; timings are rounded in the CSV)
        return t.split("## Free-view image-goal", 1)[1].split("## Free-view, pooled", 1)[0]

    assert strip(md2.read_text()) == strip(text)
    assert main(["benchmark", "--report", str(tmp_path / "runs" / "oracle" / "summary.json"), "--out",
                 str(tmp_path / "s.md")]) == 0
    assert "| oracle | freeview-wide | 2 | 100.0 | 1.000 |" in (tmp_path / "s.md").read_text()

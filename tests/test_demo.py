from __future__ import annotations

import json

import pytest

from iglnav_geo.cli import main


def test_demo_writes_the_report(tmp_path, capsys):
    out = tmp_path / "demo"
    try:
        import rerun  # noqa: F401
        rrd = tmp_path / "demo.rrd"
    except ImportError:  # the optional extra .[viz]: the log is tested where it installs
        rrd = None
    assert main(["demo", "--out", str(out)] + (["--rerun", str(rrd)] if rrd else [])) == 0
    text = capsys.readouterr().out
    assert "report.html" in text
    assert "agent igl" in text and "localized the goal camera" in text
    for name in ("episodes.json.gz", "results.json", "goal.png", "topdown.png", "config.json", "goal_at_estimate.png"):
        assert (out / name).is_file(), name
    res = json.loads((out / "results.json").read_text())
    from iglnav_geo.pipelines.demo import DEMO_SCENE, DEMO_SEED, summary_lines

    # the igl agent, no privileged input, on the benchmark's first easy episode
    assert res["config"]["scene"] == DEMO_SCENE and res["config"]["seed"] == DEMO_SEED
    assert res["summary"]["episodes"] == 1 and res["summary"]["success_rate"] == 1.0
    assert res["summary"]["agent"] == "igl" and res["summary"]["protocol"] == "freeview-narrow"
    e = res["episodes"][0]
    # the row's figures agree with each other: steps = actions taken, SPL from the geodesic and the path length
    assert e["steps"] == sum(e["actions"].values()) and e["actions"]["stop"] == 1
    assert e["spl"] == pytest.approx(e["geodesic_distance"] / max(e["path_length"], e["geodesic_distance"]))
    assert e["distance_to_goal"] <= res["summary"]["success_distance_m"]
    # what the CLI printed is the pipeline's own summary of these results, and the page opens with it
    lines = summary_lines(res)
    assert f"in {e['steps']} steps" in lines[0] and all(line in text for line in lines)
    loc = res["localization"]
    assert loc["goal_localized"] and loc["goal_error_xy_m"] < 0.3, loc
    import cv2

    goal = cv2.imread(str(out / "goal.png"))
    assert goal is not None and goal.shape[:2] != (240, 320) and goal.std() > 5
    assert cv2.imread(str(out / "topdown.png")).shape[0] > 100
    # the map built from the agent's views renders the goal camera's view close to the goal photo
    m = res["mapping"]
    assert (out / "map" / "map.ply").is_file() and (out / "map" / "embedding.npz").is_file()
    assert m["gaussians"] > 10_000 and m["goal_view_coverage"] > 0.8
    assert m["goal_view_psnr_db"] > 17.0
    assert m["goal_view_median_depth_error_m"] < 0.02
    assert m["goal_view_median_depth_error_m"] < m["goal_view_median_depth_error_centre_depth_m"]
    side = cv2.imread(str(out / "goal_from_map.png"))
    assert side.shape[1] == 2 * goal.shape[1]

    # the self-contained page: every image embedded, the summary, the metrics with units; in a real browser
    import html as html_lib

    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 5 and "Timings per stage" in html
    assert all(html_lib.escape(line) in html for line in lines)
    assert ">SPL (success weighted by path length)<" in html and ">distance to goal (m)<" in html
    assert '<figure class="wide">' in html                       # the top-down map at the page's width
    assert "step 15" in html and "Goal localization" in html     # a bird's-eye snapshot during the run
    from tests._browser import chromium, open_in_browser

    if chromium() is not None:
        seen = open_in_browser(out / "report.html", screenshot=tmp_path / "report.png")
        assert len(seen["images"]) >= 4 and all(i["w"] > 0 for i in seen["images"]), seen["images"]
        assert "success" in seen["text"] and "Timings per stage" in seen["text"]
        assert cv2.imread(str(tmp_path / "report.png")).std() > 1.0
    if rrd is not None:
        from iglnav_geo.rerun_log import entity_paths

        paths = entity_paths(rrd)
        assert {"/world/agent/camera", "/world/map", "/world/trajectory", "/world/goal/camera"} <= paths, paths


def test_demo_refuses_an_unknown_agent_or_difficulty(tmp_path, capsys):
    out = tmp_path / "demo"
    for args in (["--agent", "nobody"], ["--difficulty", "extreme"]):
        assert main(["demo", "--out", str(out)] + args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and args[1] in err[0]
    assert not out.exists()


def test_demo_refuses_a_rerun_path_in_a_missing_folder(tmp_path, capsys):
    pytest.importorskip("rerun", reason="rerun-sdk not installed (optional extra .[viz])")
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--rerun", str(tmp_path / "nope" / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "does not exist" in err[0]
    assert not out.exists()

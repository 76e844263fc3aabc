"""``iglnav calibrate stopper``: tau chosen from the stopper's samples, the result file, the help's example, and one
line ``error: ...`` with exit 2 (nothing written) for bad input."""
from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest

from iglnav_geo.cli import main
from test_cli_user_errors import bad  # exit 2, one line, no traceback, nothing written


def _rows() -> list:
    """Stopper samples as calibrate_files records them: 4 in view (inliers 40, 60, 80, 15), 4 not (0, 5, 12, 30);
    the pose check passes for the in-view 60 and 80 only."""
    good = {"inliers": 30, "distance_m": 1.2}
    weak = {"inliers": 4, "distance_m": 6.0}
    rows = [{"inliers": v, "in_view": True, "seconds": 0.5, "pose": good if v >= 60 else weak}
            for v in (40, 60, 80, 15)]
    rows += [{"inliers": v, "in_view": False, "seconds": 0.25, "pose": weak if v else None} for v in (0, 5, 12, 30)]
    return rows


def _result(tmp_path: Path, rows=None, name="earlier.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps({"tau": 0, "rows": _rows() if rows is None else rows,
                             "inputs": [{"file": "e.json.gz", "protocol": "freeview-narrow", "episodes": 2}],
                             "options": {"per_path": 6}}))
    return p


def test_help_shows_an_example(capsys):
    assert main(["calibrate", "stopper", "--help"]) == 0
    out = capsys.readouterr().out
    assert "Example: iglnav calibrate stopper" in out and "--min-precision" in out and "stopper_tau" in out


def test_rows_choose_tau_and_write_the_result(tmp_path, capsys):
    src = _result(tmp_path)
    out = tmp_path / "stopper.json"
    assert main(["calibrate", "stopper", "--rows", str(src), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    res = json.loads(out.read_text())
    # precision >= 0.9 first reached at tau 30 (60, 80 and 40 fire, none of the out-of-view samples): recall 3/4
    assert res["tau"] == 30 and "Chosen tau 30" in text and "stopper_tau: 30" in text
    c = res["chosen"]
    assert (c["precision"], c["recall"], c["fires"], c["samples"], c["in_view"]) == (1.0, 0.75, 3, 8, 4)
    assert c["seconds_per_check"] == pytest.approx(0.375)
    # the full rule at tau 30 with the default pose check (>= 12 pose inliers within 3 m): 60 and 80 only
    p = res["with_pose_check"]
    assert (p["min_pose_inliers"], p["max_distance_m"], p["fires"], p["precision"], p["recall"]) == \
        (12, 3.0, 2, 1.0, 0.5)
    assert len(res["sweep"]) == 101 and res["sweep"][12]["fires"] == 5 and len(res["rows"]) == 8
    assert res["inputs"][0]["protocol"] == "freeview-narrow" and res["rows_from"] == str(src)


def test_min_precision_and_stopper_config_change_the_choice(tmp_path, capsys):
    src = _result(tmp_path)
    gz = tmp_path / "earlier.json.gz"
    gz.write_bytes(gzip.compress(src.read_bytes()))
    cfg = tmp_path / "stopper.yaml"
    cfg.write_text("min_pose_inliers: 0\n")
    out = tmp_path / "r.json"
    assert main(["calibrate", "stopper", "--rows", str(gz), "--min-precision", "0.7", "--stopper-config", str(cfg),
                 "--out", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    res = json.loads(out.read_text())
    # precision >= 0.7 is first reached at tau 12: every in-view sample fires, of the others only 30 (0.8, recall 1)
    assert res["tau"] == 12 and res["chosen"]["precision"] == 0.8 and res["chosen"]["recall"] == 1.0
    assert res["with_pose_check"]["min_pose_inliers"] == 0 and res["with_pose_check"]["fires"] == 5
    assert "rows" not in printed and printed["tau"] == 12


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    src = _result(tmp_path)
    out = tmp_path / "r.json"
    assert "EPISODES / --rows" in bad(capsys, tmp_path, "calibrate", "stopper", "--out", out)
    assert "not both" in bad(capsys, tmp_path, "calibrate", "stopper", tmp_path / "e.json", "--rows", src,
                              "--out", out)
    assert "episode file not found" in bad(capsys, tmp_path, "calibrate", "stopper", tmp_path / "missing.json.gz",
                                            "--out", out)
    assert "--min-precision" in bad(capsys, tmp_path, "calibrate", "stopper", "--rows", src, "--min-precision",
                                     "1.5", "--out", out)
    assert "suffix" in bad(capsys, tmp_path, "calibrate", "stopper", "--rows", src, "--out", tmp_path / "r.txt")
    assert "result file not found" in bad(capsys, tmp_path, "calibrate", "stopper", "--rows",
                                           tmp_path / "none.json", "--out", out)
    empty = _result(tmp_path, rows=[{"inliers": "many"}], name="empty.json")
    assert "no stopper samples" in bad(capsys, tmp_path, "calibrate", "stopper", "--rows", empty, "--out", out)
    (tmp_path / "bad.yaml").write_text("tua: 3\n")
    assert "tua" in bad(capsys, tmp_path, "calibrate", "stopper", "--rows", src, "--stopper-config",
                         tmp_path / "bad.yaml", "--out", out)
    nojson = tmp_path / "episodes.json"
    nojson.write_text("{not json")
    assert "not valid" in bad(capsys, tmp_path, "calibrate", "stopper", nojson, "--out", out)
    assert "--map-stride" in bad(capsys, tmp_path, "calibrate", "stopper", nojson, "--map-stride", "0",
                                  "--out", out)


@pytest.mark.slow
def test_calibrates_on_a_generated_episode(tmp_path, capsys):
    """The whole path on one simulator episode: a map along its path, the stopper asked at 2 x 2 poses near the
    goal and 2 elsewhere; the result's samples and figures agree with each other, and --rows gives the same tau."""
    ep = tmp_path / "e.json.gz"
    assert main(["episodes", "builtin:apartment-3", "--protocol", "freeview-narrow", "--n", "1", "--seed", "0",
                 "--out", str(ep), "--quiet"]) == 0
    out = tmp_path / "s.json"
    assert main(["calibrate", "stopper", str(ep), "--per-path", "2", "--yaws", "2", "--far", "2",
                 "--explore-yaws", "4", "--map-stride", "4", "--out", str(out), "--quiet"]) == 0
    res = json.loads(out.read_text())
    rows = res["rows"]
    assert len(rows) == 6 and res["inputs"][0]["samples"] == 6 and {r["protocol"] for r in rows} == {"freeview-narrow"}
    assert 1 <= res["chosen"]["in_view"] <= 4                       # some of the near-goal poses see the goal
    assert res["chosen"]["fires"] == sum(r["inliers"] > res["tau"] for r in rows)
    assert max(r["inliers"] for r in rows if r["in_view"]) > 0
    capsys.readouterr()
    again = tmp_path / "again.json"
    assert main(["calibrate", "stopper", "--rows", str(out), "--out", str(again)]) == 0
    assert json.loads(again.read_text())["tau"] == res["tau"]

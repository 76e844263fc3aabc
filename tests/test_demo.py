from __future__ import annotations

import json

from iglnav_geo.cli import main


def test_demo_writes_the_report(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "oracle" in text
    for name in ("episodes.json.gz", "results.json", "goal.png", "topdown.png", "config.json"):
        assert (out / name).is_file(), name
    res = json.loads((out / "results.json").read_text())
    assert res["summary"]["episodes"] == 1 and res["summary"]["success_rate"] == 1.0
    assert res["summary"]["agent"] == "oracle" and res["summary"]["protocol"] == "freeview-narrow"
    import cv2

    goal = cv2.imread(str(out / "goal.png"))
    assert goal is not None and goal.shape[:2] != (240, 320) and goal.std() > 5
    assert cv2.imread(str(out / "topdown.png")).shape[0] > 100

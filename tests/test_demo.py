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
    # the map built from the agent's views renders the goal camera's view close to the goal photo
    m = res["mapping"]
    assert (out / "map" / "map.ply").is_file() and (out / "map" / "embedding.npz").is_file()
    assert m["gaussians"] > 10_000 and m["goal_view_coverage"] > 0.8
    assert m["goal_view_psnr_db"] > 17.0              # measured 19.2 dB on builtin:apartment-0 (photo textures; 25.0 procedural)
    assert m["goal_view_median_depth_error_m"] < 0.02  # measured 0.5 cm
    assert m["goal_view_median_depth_error_m"] < m["goal_view_median_depth_error_centre_depth_m"]  # 3.7 cm
    side = cv2.imread(str(out / "goal_from_map.png"))
    assert side.shape[1] == 2 * goal.shape[1]

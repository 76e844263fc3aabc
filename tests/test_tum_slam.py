"""SLAM against motion capture on the shared TUM freiburg1_rpy segment: ATE, per-frame relative error and path length
of the default configuration on a small slice, with tighter bounds than test_tum_segment.py's."""
from __future__ import annotations

import pytest

from conftest import shared_path

SEGMENT = "tum-freiburg1-rpy-0-359"


def _run(tmp_path, capsys, frames: str) -> dict:
    import json

    from iglnav_geo.cli import main

    args = ["odometry", str(shared_path(SEGMENT)), "--method", "slam", "--frames", frames,
            "--out", str(tmp_path / "t.txt"), "--json", "--quiet"]
    rc = main(args)
    out = capsys.readouterr()
    assert rc == 0, out.err
    return json.loads(out.out)


@pytest.mark.shared_data
@pytest.mark.slow
def test_slam_defaults_on_the_first_60_frames_against_motion_capture(tmp_path, capsys):
    """``odometry --method slam --frames 0:60`` with the defaults. Measured: ATE 5.12 cm, RPE 6.40 mm per frame, path
    0.43 m against 0.19 m true (the trajectory smoother, SlamConfig.smooth; unsmoothed 5.63 cm, 12.9 mm). A run this
    short tracks against a young map, and the shared render (TrackConfig.render_every 6, kept through optimisations:
    SlamConfig.keep_render) costs here: with a render shared by 3 frames and redone at each optimisation 2.81 cm /
    4.53 mm / 0.37 m, while over the longer segments the shared render wins (TUM 180..359 1.83 -> 1.42 cm;
    docs/tuning.md, SLAM)."""
    s = _run(tmp_path, capsys, "0:60")
    assert s["frames"] == 60 and abs(s["gt_path_length_m"] - 0.189) < 0.005
    assert s["ate_rmse_m"] < 0.06
    assert s["rpe_m"] < 0.007
    assert s["path_length_m"] < 2.5 * s["gt_path_length_m"]

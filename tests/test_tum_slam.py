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
    """``odometry --method slam --frames 0:60`` with the defaults. Measured: ATE 2.81 cm, RPE 4.53 mm per frame, path
    0.37 m against 0.19 m true (the trajectory smoother, SlamConfig.smooth); without the smoother 3.34 cm, 12.4 mm,
    0.65 m (the jitter along the turn / sideways-shift direction)."""
    s = _run(tmp_path, capsys, "0:60")
    assert s["frames"] == 60 and abs(s["gt_path_length_m"] - 0.189) < 0.005
    assert s["ate_rmse_m"] < 0.035
    assert s["rpe_m"] < 0.006
    assert s["path_length_m"] < 2.5 * s["gt_path_length_m"]

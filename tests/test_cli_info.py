"""`iglnav info`: JSON keys and values on real data, human summary, help with an example."""
from __future__ import annotations

import pytest

import json

from conftest import shared_path
from iglnav_geo.cli import main


def _info_json(capsys, *args) -> dict:
    rc = main(["info", *map(str, args), "--json"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    return json.loads(out.out)


@pytest.mark.shared_data
def test_info_7scenes_json(capsys):
    d = _info_json(capsys, shared_path("7scenes-redkitchen"))
    assert d["format"] == "7scenes" and d["frames"] == 300 and d["poses"] is True
    assert d["camera"] == {"width": 640, "height": 480, "fx": 585.0, "fy": 585.0, "cx": 320.0, "cy": 240.0}
    assert d["depth_scale"] == 1000.0 and d["timestamps"][0] == 0.0
    assert 0.5 < d["first_frame"]["valid_depth_fraction"] <= 1.0 and d["checked_frames"] == 1
    assert d["world"].startswith("z-up")


@pytest.mark.shared_data
def test_info_other_real_formats(capsys):
    d = _info_json(capsys, shared_path("replica-office0"))
    assert (d["format"], d["frames"], d["camera"]["width"], d["depth_scale"]) == ("replica", 4, 1200, 6553.5)
    d = _info_json(capsys, shared_path("open3d-testdata", "RGBD"), "--check")
    assert (d["format"], d["frames"], d["poses"], d["checked_frames"]) == ("redwood", 5, True, 5)
    d = _info_json(capsys, shared_path("3dmatch-seq01"), "--format", "3dmatch")
    assert d["format"] == "7scenes" and d["frames"] == 5 and abs(d["camera"]["fx"] - 570.342205) < 1e-6


@pytest.mark.shared_data
def test_info_human_summary(capsys):
    assert main(["info", str(shared_path("7scenes-redkitchen"))]) == 0
    out = capsys.readouterr().out
    assert "7scenes, 300 frames" in out and "fx=585" in out and "poses: yes" in out


def test_info_help_has_example(capsys):
    assert main(["info", "--help"]) == 0
    assert "Example: iglnav info" in capsys.readouterr().out


@pytest.mark.shared_data
def test_info_format_override_mismatch(capsys):
    rc = main(["info", str(shared_path("7scenes-redkitchen")), "--format", "replica"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "is not a 'replica' dataset" in err[0] and "traj.txt" in err[0]

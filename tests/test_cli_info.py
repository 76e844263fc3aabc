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


@pytest.mark.shared_data
def test_info_tum_says_lens_model_and_association(capsys, tmp_path):
    data = shared_path("tum-freiburg1-rpy-0-359")
    d = _info_json(capsys, data, "--camera-json", tmp_path / "cam.json")
    assert d["format"] == "tum" and d["frames"] == 357 and d["association"]["max_difference_s"] == 0.02
    assert d["lens"]["coefficients"] == [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]
    assert "undistorted at read time" in d["lens"]["model"] and d["lens"]["new_camera"] == "no_border"
    # the frames are the undistorted pinhole camera, and that is what the camera file holds
    assert json.loads((tmp_path / "cam.json").read_text()) == d["camera"] and abs(d["camera"]["fx"] - 546.75) < 0.05
    assert "frames" not in d["camera_json"] and "undistort" in d["camera_json"]["note"]
    assert main(["info", str(data)]) == 0
    out = capsys.readouterr().out
    assert "lens: opencv radial-tangential" in out and "0.2624 -0.9531" in out
    assert "within 20 ms" in out and "the colour timestamp" in out


@pytest.mark.shared_data
def test_info_camera_json_7scenes_writes_colour_and_depth_cameras(capsys, tmp_path):
    d = _info_json(capsys, shared_path("7scenes-redkitchen"), "--camera-json", tmp_path / "cam.json")
    assert json.loads((tmp_path / "cam.json").read_text())["fx"] == 525.5       # the colour photos' camera
    assert json.loads((tmp_path / "cam.depth.json").read_text())["fx"] == 585.0  # the frames' (depth) camera
    assert d["camera_json"]["frames"] == str(tmp_path / "cam.depth.json") and d["lens"]["model"].startswith("pinhole")
    assert main(["info", str(shared_path("7scenes-redkitchen")), "--camera-json", str(tmp_path / "c2.json")]) == 0
    out = capsys.readouterr().out
    assert "camera of the colour photos" in out and "c2.depth.json" in out and "depth camera" in out


@pytest.mark.shared_data
def test_info_wrong_size_7scenes_image_names_the_file(capsys, tmp_path):
    import shutil

    import cv2

    src = shared_path("7scenes-redkitchen")
    for n in range(2):
        for ext in ("color.jpg", "depth.png", "pose.txt"):
            shutil.copy(src / f"frame-{n:06d}.{ext}", tmp_path / f"frame-{n:06d}.{ext}")
    img = cv2.imread(str(tmp_path / "frame-000001.color.jpg"))
    cv2.imwrite(str(tmp_path / "frame-000001.color.jpg"), cv2.resize(img, (320, 240)))
    assert main(["info", str(tmp_path), "--check", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "frame-000001.color.jpg" in err[0] and "320x240" in err[0] and "640x480" in err[0]

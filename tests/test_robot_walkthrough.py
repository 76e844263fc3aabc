"""The robot walkthrough (README, walkthrough 3) at a smaller size: a 7-Scenes replay with
``--odometry auto`` (slam: the replay's recorded poses only score the run) and a goal photo from another recording
(frame 150 of the 300..499 segment, its raw colour JPEG with the colour camera). It must end with the goal in a
frame the user can use (goal_pose.json: the odometry frame named, the gravity-aligned pose) and a picture."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_path
from iglnav_geo.cli import main

COLOUR_CAMERA = {"width": 640, "height": 480, "fx": 525.5, "fy": 525.5, "cx": 320.0, "cy": 240.0}


@pytest.mark.slow
@pytest.mark.shared_data
def test_robot_walkthrough_writes_the_goal_pose_and_its_picture(tmp_path, capsys):
    import cv2

    from iglnav_geo.data import open_dataset
    from iglnav_geo.geometry import se3

    seg, other = shared_path("7scenes-redkitchen"), shared_path("7scenes-redkitchen-300-499")
    cam = tmp_path / "colour_cam.json"
    assert main(["info", str(other), "--camera-json", str(cam)]) == 0  # the camera of the colour photos
    assert json.loads(cam.read_text()) == COLOUR_CAMERA
    out = tmp_path / "robot"
    photo = other / "frame-000150.color.jpg"
    rc = main(["run-robot", str(seg), "--frames", "120:240:3", "--odometry", "auto", "--agent", "igl",
               "--goal-photo", str(photo), "--goal-camera", str(cam), "--out", str(out), "--quiet"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "odometry slam" in text and "goal camera at (" in text and "in the odometry frame (the first camera" in text
    p = json.loads((out / "goal_pose.json").read_text())
    assert p["localized"] and p["frame"].startswith("the odometry frame")
    T = np.asarray(p["T_world_cam"])
    assert T.shape == (4, 4) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
    ga = p["gravity_aligned"]
    assert "estimated from the surface normals" in ga["gravity"]
    A = np.asarray(ga["T_aligned_world"])
    assert np.allclose(np.asarray(ga["T_world_cam"]), A @ T, atol=1e-9)
    # gravity is right: the aligned frame's up, seen in the odometry frame (the first replayed camera, frame 120),
    # is the recording's up (7-Scenes is read z-up) seen from that camera
    R0 = open_dataset(seg).poses()[120][:3, :3]
    up_true, up_est = R0.T @ np.array([0.0, 0.0, 1.0]), A[2, :3] / np.linalg.norm(A[2, :3])
    gravity_deg = np.degrees(np.arccos(np.clip(up_true @ up_est, -1.0, 1.0)))
    assert gravity_deg < 3.0, gravity_deg  # measured 2.1
    # and the goal camera's pitch there is the true pitch, within the goal estimate's own error (about 5 deg)
    _, T_true = open_dataset(other).goal_image(150)
    true_pitch = np.degrees(np.arcsin(T_true[2, 2]))
    assert abs(ga["pitch_deg"] - true_pitch) < 8.0, (ga["pitch_deg"], true_pitch)
    gw = p["ground_truth_world"]  # the replay records poses: the goal there, for scoring
    dt, dr = se3.pose_error(np.asarray(gw["T_world_cam"]), T_true)
    assert dt < 0.5 and np.degrees(dr) < 10.0, (dt, np.degrees(dr))
    img = cv2.imread(str(out / "goal.png"))
    assert img is not None and img.shape[0] >= 480 and img.shape[1] > 900
    assert (out / "trajectory.txt").is_file() and (out / "run.json").is_file()
    s = json.loads((out / "run.json").read_text())["summary"]
    assert s["odometry"] == "slam" and s["goal"]["files"] == [str(out / "goal_pose.json"), str(out / "goal.png")]

"""A goal photo whose camera file carries lens distortion is undistorted once, when the goal is read."""
import json

import cv2
import numpy as np

from iglnav_geo.geometry.camera import Camera, Distortion, Undistorter
from iglnav_geo.pipelines.localization_jobs import read_goal

TUM_FR1 = [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]


def _chequer(h, w, sq=16):
    yy, xx = np.mgrid[0:h, 0:w]
    return ((((yy // sq) + (xx // sq)) % 2) * 255).astype(np.uint8)


def test_a_distorted_goal_camera_gives_the_undistorted_photo_and_its_pinhole_camera(tmp_path):
    w, h = 320, 240
    raw = Camera(w, h, 258.6, 258.2, 159.3, 127.6)
    grey = _chequer(h, w)
    rgb = np.dstack([grey] * 3)
    depth_mm = np.full((h, w), 1500, np.uint16)
    cv2.imwrite(str(tmp_path / "g.png"), rgb[..., ::-1])
    cv2.imwrite(str(tmp_path / "g_depth.png"), depth_mm)
    cam_file = tmp_path / "cam.json"
    cam_file.write_text(json.dumps({"width": w, "height": h, "fx": raw.fx, "fy": raw.fy, "cx": raw.cx,
                                    "cy": raw.cy, "distortion": TUM_FR1}))

    goal = read_goal(str(tmp_path / "g.png"), str(tmp_path / "g_depth.png"), str(cam_file), None)

    want = Undistorter(raw, Distortion.from_sequence(TUM_FR1))
    assert goal.camera == want.camera and goal.camera != raw  # the pinhole camera of the undistorted photo
    assert goal.rgb.shape == rgb.shape
    np.testing.assert_array_equal(goal.rgb, want.rgb(rgb))
    assert np.abs(goal.rgb.astype(int) - rgb.astype(int)).mean() > 5.0  # k1 = 0.26 moves the border squares
    # nearest-neighbour depth: only measured values, no black border with the no-border camera
    assert set(np.unique(goal.depth)) <= {0.0, 1.5} and (goal.depth == 1.5).mean() > 0.99


def test_a_pinhole_goal_camera_leaves_the_photo_as_it_is(tmp_path):
    w, h = 64, 48
    rgb = np.dstack([_chequer(h, w, 8)] * 3)
    cv2.imwrite(str(tmp_path / "g.png"), rgb[..., ::-1])
    (tmp_path / "cam.json").write_text(json.dumps({"width": w, "height": h, "fx": 50.0, "fy": 50.0,
                                                   "cx": 31.5, "cy": 23.5}))
    goal = read_goal(str(tmp_path / "g.png"), None, str(tmp_path / "cam.json"), None)
    assert goal.camera == Camera(w, h, 50.0, 50.0, 31.5, 23.5)
    np.testing.assert_array_equal(goal.rgb, rgb)

from __future__ import annotations

import math

import numpy as np
import pytest

from iglnav_geo.geometry.camera import Camera
from iglnav_geo.geometry.icosphere import rotation_from_pitch_yaw
from iglnav_geo.geometry.se3 import make_pose
from iglnav_geo.sim.scenes import load_scene
from iglnav_geo.sim.sensor import Sensor, render_depth_reference, render_rgbd, render_rgbd_numpy
from tests._simscenes import box_room


@pytest.fixture(scope="module")
def apartment():
    return load_scene("builtin:apartment-2")


def test_depth_of_a_wall_is_exact_z_depth():
    sc = box_room(4.0, 4.0)
    cam = Camera.from_hfov(64, 48, math.radians(90))
    T = make_pose(rotation_from_pitch_yaw(0.0, 0.0), [1.0, 2.0, 1.2])  # looking +x at the wall x = 4
    rgb, depth = render_rgbd(sc, cam, T)
    assert rgb.shape == (48, 64, 3) and rgb.dtype == np.uint8 and depth.dtype == np.float32
    # the wall x = 4 is 3 m ahead: z-depth 3 on every pixel that sees it (the centre rows)
    assert np.allclose(depth[20:28, 14:50], 3.0, atol=1e-4)
    # floor pixels at the bottom: depth = height / tan(angle below the axis)
    v = 47
    ang = math.atan((v - cam.cy) / cam.fy)
    assert depth[v, 32] == pytest.approx(1.2 / math.tan(ang), rel=1e-3)


def test_fast_path_matches_naive_reference_and_numpy(apartment, rng):
    cam = Camera.from_hfov(80, 60, math.radians(120))
    sensor = Sensor(apartment, cam)
    for yaw in (0.3, 2.0, -2.2):
        T = make_pose(rotation_from_pitch_yaw(-0.2, yaw), [2.0, 0.7, 1.25])
        rgb, depth = sensor.render(T)
        px = np.stack([rng.integers(0, 80, 60), rng.integers(0, 60, 60)], axis=1)
        dref, tri = render_depth_reference(apartment, cam, T, px)
        dref = np.where(np.isfinite(dref) & (dref <= 10.0), dref, 0.0)
        np.testing.assert_allclose(depth[px[:, 1], px[:, 0]], dref, atol=1e-4)
        rgb2, depth2 = render_rgbd_numpy(apartment, cam, T)
        assert np.abs(rgb.astype(int) - rgb2).max() <= 1
        np.testing.assert_array_equal(depth, depth2)


def test_any_camera_and_frame_helper(apartment):
    from iglnav_geo.sim.sensor import render_frame

    cam = Camera(100, 70, 60.0, 65.0, 45.0, 30.0)
    T = make_pose(rotation_from_pitch_yaw(0.3, 1.0), [3.0, 0.8, 1.7])
    f = render_frame(apartment, cam, T, index=4)
    assert f.rgb.shape == (70, 100, 3) and f.camera == cam and f.index == 4
    assert np.allclose(f.T_world_cam, T) and (f.depth > 0).mean() > 0.95
    # world points of the frame lie inside the apartment: between its floor (z = 0) and its 2.6 m ceiling
    pts, _ = f.points_world()
    assert np.all(pts[:, 2] > -1e-3) and np.all(pts[:, 2] < 2.6 + 1e-3)


def test_max_depth_and_misses_are_invalid():
    sc = box_room(20.0, 4.0)
    cam = Camera.from_hfov(32, 24, math.radians(60))
    _, depth = render_rgbd(sc, cam, make_pose(rotation_from_pitch_yaw(0.0, 0.0), [1.0, 2.0, 1.25]), max_depth=10.0)
    assert depth[12, 16] == 0.0  # the far wall is 19 m away
    rgb, depth = render_rgbd(sc, cam, make_pose(rotation_from_pitch_yaw(0.0, 0.0), [-5.0, 2.0, 1.25]))
    assert depth[12, 16] > 0  # from outside the single-sided walls still hit (no culling)

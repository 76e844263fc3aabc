"""Redwood / Open3D log format on Open3D's TestData (real log and camera files) and a synthetic round trip."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_path
from iglnav_geo.data import open_dataset, read_open3d_log, write_open3d_log
from iglnav_geo.data.redwood import read_open3d_camera
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera
from test_data_7scenes import reprojection_error


@pytest.mark.shared_data
def test_open3d_testdata_log_and_camera():
    root = shared_path("open3d-testdata", "RGBD")
    ds = open_dataset(root)
    assert ds.format == "redwood" and len(ds) == 5 and ds.has_poses
    assert ds.camera == Camera(640, 480, 525.0, 525.0, 319.5, 239.5)
    assert ds.meta["intrinsics"].endswith("camera_primesense.json")
    assert ds.meta["trajectory"].endswith("trajectory.log")
    ids, P = read_open3d_log(root / "trajectory.log")
    assert list(ids) == [0, 1, 2, 3, 4]
    np.testing.assert_allclose(ds.poses(), P)
    np.testing.assert_allclose(P[0, 0], [-0.2739592186924325, 0.021819345900466677, -0.9614937663021573,
                                         -0.31057997014702826], atol=1e-6)
    err, n = reprojection_error(ds[0], ds[4])  # the poses are camera-to-world: depth agrees across frames
    assert n > 100_000 and err < 0.015
    odo = open_dataset(root, trajectory=root / "odometry.log")
    assert odo.meta["trajectory"].endswith("odometry.log") and odo.has_poses


def test_open3d_camera_json_is_column_major(tmp_path):
    f = tmp_path / "cam.json"
    f.write_text(json.dumps({"width": 64, "height": 48, "intrinsic_matrix": [50, 0, 0, 0, 51, 0, 31.5, 23.0, 1]}))
    assert read_open3d_camera(f) == Camera(64, 48, 50.0, 51.0, 31.5, 23.0)


def test_redwood_synthetic_round_trip(tmp_path, rng):
    import cv2

    (tmp_path / "image").mkdir()
    (tmp_path / "depth").mkdir()
    poses, depths = [], []
    for i in range(3):
        d = rng.integers(1, 9000, size=(48, 64)).astype(np.uint16)
        cv2.imwrite(str(tmp_path / "depth" / f"{i:06d}.png"), d)
        cv2.imwrite(str(tmp_path / "image" / f"{i:06d}.jpg"), np.zeros((48, 64, 3), np.uint8))
        poses.append(se3.se3_exp(rng.normal(size=6)))
        depths.append(d)
    write_open3d_log(tmp_path / "trajectory.log", np.stack(poses))
    ds = open_dataset(tmp_path)
    assert ds.format == "redwood" and len(ds) == 3
    assert ds.camera == Camera(64, 48, 525.0, 525.0, 319.5, 239.5)  # PrimeSense default (no camera JSON)
    for i, f in enumerate(ds):
        np.testing.assert_allclose(f.T_world_cam, poses[i], atol=1e-12)
        np.testing.assert_array_equal(f.depth, depths[i].astype(np.float32) / np.float32(1000.0))
    # a log that misses a frame is an error naming the log
    write_open3d_log(tmp_path / "trajectory.log", np.stack(poses[:2]))
    with pytest.raises(Exception, match="trajectory.log"):
        open_dataset(tmp_path)

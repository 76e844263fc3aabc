"""7-Scenes / 3DMatch reader: real data (pose convention by depth re-projection) and synthetic round trips."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_path
from iglnav_geo.data import open_dataset
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera


def reprojection_error(src, dst) -> tuple[float, int]:
    """Median |z| difference of ``src``'s depth points moved into ``dst``'s camera vs ``dst``'s depth, and count."""
    pts, _ = src.points_world()
    p_dst = se3.transform_points(se3.inverse(dst.T_world_cam), pts)
    uv, z = dst.camera.project(p_dst)
    ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    ok = (z > 0) & (ui >= 0) & (ui < dst.camera.width) & (vi >= 0) & (vi < dst.camera.height)
    d = dst.depth[vi[ok], ui[ok]]
    good = d > 0
    return float(np.median(np.abs(d[good] - z[ok][good]))), int(good.sum())


@pytest.mark.shared_data
def test_7scenes_real_frames_and_pose_convention():
    ds = open_dataset(shared_path("7scenes-redkitchen"))
    assert ds.format == "7scenes" and len(ds) == 300 and ds.has_poses
    assert ds.camera == Camera(640, 480, 585.0, 585.0, 320.0, 240.0)
    P = ds.poses()
    assert P.shape == (300, 4, 4)
    for i in (0, 150, 290):
        err, n = reprojection_error(ds[i], ds[i + 5])
        assert n > 50_000 and err < 0.015, (i, err, n)
    # a wrong convention (world-to-camera poses) must fail the same check
    a, b = ds[0], ds[40]
    assert reprojection_error(a, b)[0] < 0.015
    a.T_world_cam, b.T_world_cam = se3.inverse(a.T_world_cam), se3.inverse(b.T_world_cam)
    assert reprojection_error(a, b)[0] > 0.1


@pytest.mark.shared_data
def test_7scenes_world_is_gravity_aligned():
    ds = open_dataset(shared_path("7scenes-redkitchen"))
    P = ds.poses()
    g = np.loadtxt(shared_path("7scenes-redkitchen", "gravity-direction.txt"))
    raw = np.loadtxt(shared_path("7scenes-redkitchen", "frame-000000.pose.txt"))
    # gravity in the dataset world, mapped through the alignment, is -z
    A = P[0] @ se3.inverse(raw)
    np.testing.assert_allclose(A[:3, :3] @ (g / np.linalg.norm(g)), [0, 0, -1], atol=1e-4)
    # the camera's image-down axis (y) points mostly downwards in a hand-held recording
    assert np.median(P[:, 2, 1]) < -0.5
    raw_ds = open_dataset(shared_path("7scenes-redkitchen"), gravity_align=False)
    np.testing.assert_allclose(raw_ds.poses()[0], raw, atol=2e-4)  # re-orthonormalised


@pytest.mark.shared_data
def test_7scenes_lazy_views_and_frames():
    ds = open_dataset(shared_path("7scenes-redkitchen"))
    v = ds[10:40:10]
    assert len(v) == 3 and list(v.indices()) == [10, 20, 30]
    np.testing.assert_allclose(v.timestamps(), [10 / 30, 20 / 30, 30 / 30])
    f = v[1]
    assert f.index == 20 and f.rgb.dtype == np.uint8 and f.rgb.shape == (480, 640, 3)
    assert f.depth.dtype == np.float32 and f.depth.min() == 0.0 and 0.3 < np.median(f.depth[f.depth > 0]) < 5
    np.testing.assert_allclose(f.T_world_cam, ds.poses()[20])
    assert [fr.index for fr in v] == [10, 20, 30]
    assert v[-1].index == 30
    with pytest.raises(IndexError):
        v[3]


@pytest.mark.shared_data
def test_3dmatch_real_seq_folder():
    ds = open_dataset(shared_path("3dmatch-seq01"))
    assert ds.format == "7scenes" and len(ds) == 5 and ds.has_poses
    assert ds.camera.fx == pytest.approx(570.342205)
    assert [r.meta["frame_id"] for r in ds.records] == [0, 1, 2, 116, 422]
    err, n = reprojection_error(ds[0], ds[2])
    assert n > 10_000 and err < 0.03


def _write_7scenes(root, rng, n=3, with_k=True, jpg=False):
    import cv2

    root.mkdir(parents=True, exist_ok=True)
    K = np.array([[500.0, 0, 31.5], [0, 510.0, 23.5], [0, 0, 1]])
    if with_k:
        np.savetxt(root / "camera-intrinsics.txt", K)
    poses, depths, rgbs = [], [], []
    for i in range(n):
        T = se3.se3_exp(rng.normal(size=6) * 0.3)
        d = rng.integers(0, 5000, size=(48, 64)).astype(np.uint16)
        d[0, 0] = 65535
        rgb = rng.integers(0, 255, size=(48, 64, 3)).astype(np.uint8)
        np.savetxt(root / f"frame-{i:06d}.pose.txt", T)
        cv2.imwrite(str(root / f"frame-{i:06d}.depth.png"), d)
        cv2.imwrite(str(root / f"frame-{i:06d}.color.{'jpg' if jpg else 'png'}"), rgb[..., ::-1])
        poses.append(T), depths.append(d), rgbs.append(rgb)
    return K, poses, depths, rgbs


def test_7scenes_synthetic_round_trip(tmp_path, rng):
    K, poses, depths, rgbs = _write_7scenes(tmp_path / "scene", rng)
    ds = open_dataset(tmp_path / "scene")
    assert ds.format == "7scenes" and len(ds) == 3
    assert ds.camera == Camera(64, 48, 500.0, 510.0, 31.5, 23.5)
    assert ds.meta["world"].startswith("dataset")
    for i, f in enumerate(ds):
        np.testing.assert_allclose(f.T_world_cam, poses[i], atol=1e-12)
        expect = depths[i].astype(np.float32) / 1000.0
        expect[0, 0] = 0.0  # 65535 = invalid
        np.testing.assert_array_equal(f.depth, expect)
        np.testing.assert_array_equal(f.rgb, rgbs[i])


def test_7scenes_default_intrinsics_and_seq_folders(tmp_path, rng):
    import cv2

    for s in ("seq-01", "seq-02"):
        d = tmp_path / "scene" / s
        d.mkdir(parents=True)
        for i in range(2):
            cv2.imwrite(str(d / f"frame-{i:06d}.depth.png"), np.full((480, 640), 1500, np.uint16))
            cv2.imwrite(str(d / f"frame-{i:06d}.color.png"), np.zeros((480, 640, 3), np.uint8))
            np.savetxt(d / f"frame-{i:06d}.pose.txt", np.eye(4))
    ds = open_dataset(tmp_path / "scene", format="7scenes")
    assert len(ds) == 4 and ds.camera == Camera(640, 480, 585.0, 585.0, 320.0, 240.0)
    assert [r.meta["sequence"] for r in ds.records] == ["seq-01", "seq-01", "seq-02", "seq-02"]
    assert np.all(np.diff(ds.timestamps()) > 0)
    f = ds[3]
    assert "default 7-Scenes" in f.meta["intrinsics"] and f.index == 3
    assert np.all(f.depth == np.float32(1.5))
    json.dumps(ds.info())  # JSON-able

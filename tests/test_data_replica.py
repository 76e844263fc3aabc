"""Replica (NICE-SLAM layout): the pose convention proven by ray-casting the scan mesh; synthetic round trip."""
from __future__ import annotations

import pytest

import json

import numpy as np

from conftest import shared_path
from iglnav_geo.data import open_dataset
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera


def raycast_depth(mesh_path, camera: Camera, T_world_cam: np.ndarray) -> np.ndarray:
    """z-depth (H, W) of the mesh seen by an OpenCV camera at ``T_world_cam`` (0 where no hit)."""
    import open3d as o3d

    mesh = o3d.t.io.read_triangle_mesh(str(mesh_path))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    T_cw = se3.inverse(T_world_cam)
    rays = scene.create_rays_pinhole(o3d.core.Tensor(camera.K), o3d.core.Tensor(T_cw), camera.width, camera.height)
    t = scene.cast_rays(rays)["t_hit"].numpy()
    dirs_cam = rays.numpy()[..., 3:] @ T_cw[:3, :3].T
    z = dirs_cam[..., 2] * t
    return np.where(np.isfinite(z), z, 0.0)


@pytest.mark.shared_data
def test_replica_office0_raycast_matches_depth():
    ds = open_dataset(shared_path("replica-office0"))
    mesh = shared_path("replica-office0", "office0_mesh.ply")
    assert ds.format == "replica" and len(ds) == 4 and ds.has_poses
    assert ds.camera == Camera(1200, 680, 600.0, 600.0, 599.5, 339.5) and ds.depth_scale == 6553.5
    assert ds.meta["trajectory_poses"] == 2000
    for i in (0, 3):
        f = ds[i]
        z = raycast_depth(mesh, f.camera, f.T_world_cam)
        ok = (z > 0) & (f.depth > 0)
        assert ok.mean() > 0.9
        err = float(np.median(np.abs(z[ok] - f.depth[ok])))
        assert err < 0.01, (i, err)
    # the OpenGL reading of the same poses (y up, -z forward) disagrees by decimetres: the check can fail
    T_gl = f.T_world_cam @ np.diag([1.0, -1.0, -1.0, 1.0])
    z = raycast_depth(mesh, f.camera, T_gl)
    ok = (z > 0) & (f.depth > 0)
    assert np.median(np.abs(z[ok] - f.depth[ok])) > 0.1


@pytest.mark.shared_data
def test_replica_world_is_z_up():
    ds = open_dataset(shared_path("replica-office0"))
    # image-down (camera y) points downwards in the world for every frame of the trajectory
    assert np.all(ds.poses()[:, 2, 1] < 0)


def test_replica_synthetic_round_trip(tmp_path, rng):
    import cv2

    scene = tmp_path / "room0"
    (scene / "results").mkdir(parents=True)
    cam = {"w": 40, "h": 30, "fx": 20.0, "fy": 21.0, "cx": 19.5, "cy": 14.5, "scale": 6553.5}
    (tmp_path / "cam_params.json").write_text(json.dumps({"camera": cam}))
    poses = [se3.se3_exp(rng.normal(size=6)) for _ in range(3)]
    np.savetxt(scene / "traj.txt", np.stack([T.reshape(-1) for T in poses]))
    depths = []
    for i in range(2):  # fewer images than poses, as in the shared copy
        d = rng.integers(0, 60000, size=(30, 40)).astype(np.uint16)
        cv2.imwrite(str(scene / "results" / f"depth{i:06d}.png"), d)
        cv2.imwrite(str(scene / "results" / f"frame{i:06d}.jpg"), np.full((30, 40, 3), 128, np.uint8))
        depths.append(d)
    ds = open_dataset(tmp_path)
    assert ds.format == "replica" and len(ds) == 2 and ds.camera == Camera(40, 30, 20.0, 21.0, 19.5, 14.5)
    for i, f in enumerate(ds):
        np.testing.assert_allclose(f.T_world_cam, poses[i], atol=1e-12)
        np.testing.assert_allclose(f.depth, depths[i] / np.float32(6553.5), rtol=1e-6)
        assert np.abs(f.rgb.astype(int) - 128).max() <= 2  # JPEG

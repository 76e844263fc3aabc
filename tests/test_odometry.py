"""Odometry on synthetic RGB-D (known poses: recovery within tolerances), degraded-tracking detection, and real
7-Scenes frames through ``open_dataset``."""
from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.data.frame import RGBDFrame
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.geometry.se3 import make_pose, so3_exp
from iglnav_geo.odometry import OdometryConfig, ate_rmse, geometry_conditioning, rpe, run_odometry
from tests.conftest import shared_path

CAM = Camera(160, 120, 120.0, 120.0, 79.5, 59.5)
# world z-up; camera looking along world +x: columns are the camera axes (x right, y down, z forward) in the world
R_LOOK_X = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _texture(p: np.ndarray) -> np.ndarray:
    """A procedural colour for world points ``(N, 3)`` -> ``(N, 3)`` uint8 (smooth, several scales)."""
    a = np.sin(7.1 * p[:, 0] + 3.3 * p[:, 2]) + np.sin(11.3 * p[:, 1] - 5.7 * p[:, 2]) \
        + 0.5 * np.sin(23.0 * (p[:, 0] + p[:, 1]))
    b = np.sin(4.1 * p[:, 1] + 9.2 * p[:, 0] * p[:, 2])
    g = 128 + 50 * a
    return np.clip(np.stack([g + 20 * b, g, g - 20 * b], axis=1), 0, 255).astype(np.uint8)


def _render(meshes, poses, cam=CAM, noise=0.002, seed=0):
    """Ray-cast depth (z, metres) with Gaussian noise of ``noise`` m, procedural colour, exact poses."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    rays_cam = cam.rays().reshape(-1, 3)  # (H*W, 3) with z = 1
    rng = np.random.default_rng(seed)
    frames = []
    for i, T in enumerate(poses):
        d = rays_cam @ T[:3, :3].T
        rays = np.concatenate([np.broadcast_to(T[:3, 3], d.shape), d], 1).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        ok = np.isfinite(t)
        z = t + rng.normal(0.0, noise, t.shape)
        depth = np.where(ok, z, 0.0).astype(np.float32)  # t along a z=1 ray is the z depth
        pts = T[:3, 3] + d * np.where(ok, t, 0.0)[:, None]
        rgb = np.where(ok[:, None], _texture(pts), 0).astype(np.uint8)
        frames.append(RGBDFrame(rgb=rgb.reshape(cam.height, cam.width, 3), depth=depth.reshape(cam.shape),
                                camera=cam, T_world_cam=T, timestamp=i / 30.0, index=i))
    return frames


def _room(seed=3):
    """A 4 m x 4 m room with a floor, four walls and a dozen boxes of different sizes (seeded)."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    parts = []
    specs = [((4.0, 4.0, 0.05), (-2, -2, -0.05)), ((4.0, 0.05, 3.0), (-2, 2, 0)), ((4.0, 0.05, 3.0), (-2, -2.05, 0)),
             ((0.05, 4.0, 3.0), (2, -2, 0)), ((0.05, 4.0, 3.0), (-2.05, -2, 0))]
    for _ in range(14):
        size = rng.uniform(0.15, 0.7, 3)
        at = (rng.uniform(-0.5, 1.7), rng.uniform(-1.8, 1.5), rng.uniform(0.0, 1.8))
        specs.append((tuple(size), at))
    for size, at in specs:
        b = o3d.geometry.TriangleMesh.create_box(*size)
        b.translate(at)
        parts.append(b)
    return parts


def _room_path(n=40):
    poses = []
    for i in range(n):
        yaw = 0.25 * np.sin(i / 12.0)
        R = so3_exp([0, 0, yaw]) @ R_LOOK_X @ so3_exp([0.05 * np.sin(i / 7.0), 0, 0])
        poses.append(make_pose(R, [-1.5 + 0.02 * i, -0.2 + 0.01 * i, 1.2 + 0.1 * np.sin(i / 9.0)]))
    return np.stack(poses)


@pytest.fixture(scope="module")
def room_frames():
    import open3d  # noqa: F401
    return _render(_room(), _room_path())


@pytest.fixture(scope="module")
def wall_frames():
    """A textured flat wall 1.5 m ahead, the camera sliding 2 cm/frame along it: no geometry constrains the slide."""
    import open3d as o3d
    wall = o3d.geometry.TriangleMesh.create_box(0.05, 20.0, 10.0)
    wall.translate((1.5, -10.0, -5.0))
    poses = np.stack([make_pose(R_LOOK_X, [0.0, 0.02 * i, 1.0]) for i in range(25)])
    return _render([wall], poses)


def _cfg(**kiss):
    cfg = OdometryConfig()
    cfg.kiss.pixel_stride = 1
    for k, v in kiss.items():
        setattr(cfg.kiss, k, v)
    return cfg


def test_kiss_icp_recovers_a_synthetic_room_trajectory(room_frames):
    gt = np.stack([f.T_world_cam for f in room_frames])
    res = run_odometry(room_frames, "kiss-icp", _cfg(voxel_size=0.04), align_first_to="gt")
    assert res.poses.shape == (40, 4, 4)
    np.testing.assert_allclose(res.poses[0], gt[0], atol=1e-12)  # starts at the first ground-truth pose
    assert ate_rmse(res.poses, gt) < 0.01  # 1 cm on a 0.9 m path with noise-free depth
    assert rpe(res.poses, gt, 1) < 0.005
    assert res.seconds_per_frame > 0
    assert res.health_summary()["tracking"] == "ok"
    assert np.all(res.timestamps == np.array([f.timestamp for f in room_frames]))


def test_open3d_rgbd_odometry_recovers_the_room(room_frames):
    gt = np.stack([f.T_world_cam for f in room_frames])
    res = run_odometry(room_frames, "open3d")
    np.testing.assert_allclose(res.poses[0], np.eye(4))
    # hybrid RGB-D odometry is biased by the synthetic scene's sharp depth edges (2.7 cm measured); standing still
    # would score 0.25 m
    assert ate_rmse(res.poses, gt) < 0.04
    assert rpe(res.poses, gt, 1) < 0.01
    assert res.health_summary()["lost"] == 0


def test_a_flat_wall_is_flagged_and_the_combined_method_keeps_the_motion(wall_frames):
    gt = np.stack([f.T_world_cam for f in wall_frames])
    true_len = 0.02 * (len(gt) - 1)
    kiss = run_odometry(wall_frames, "kiss-icp", _cfg())
    s = kiss.health_summary()
    assert s["tracking"] != "ok"
    assert s["reasons"].get("weak_geometry", 0) >= len(gt) - 1  # every frame is reported
    # point-to-point ICP on a plane cannot see the slide: it under-estimates it (the reason to flag it)
    kiss_len = np.linalg.norm(kiss.poses[-1][:3, 3] - kiss.poses[0][:3, 3])
    comb = run_odometry(wall_frames, "combined", _cfg())
    comb_len = np.linalg.norm(comb.poses[-1][:3, 3] - comb.poses[0][:3, 3])
    assert comb.health_summary()["pose_sources"].get("open3d", 0) >= len(gt) // 2
    # Open3D's multithreaded RGB-D odometry is not bit-repeatable: over 6 runs the combined path length was
    # 1.01-1.09 of the truth (once 1.104 under pytest -n 2); KISS-ICP alone gives 0.001. 20 % keeps
    # the test able to fail on a lost (or doubled) slide, and the direction must be the true one within ~8 deg.
    assert abs(comb_len - true_len) < 0.2 * true_len
    assert abs(comb_len - true_len) < 0.5 * abs(kiss_len - true_len)
    true_dir = (np.linalg.inv(gt[0]) @ gt[-1])[:3, 3]
    est_dir = comb.poses[-1][:3, 3] - comb.poses[0][:3, 3]
    assert est_dir @ true_dir / (np.linalg.norm(est_dir) * np.linalg.norm(true_dir)) > 0.99
    assert ate_rmse(comb.poses, gt) < 0.02


def test_conditioning_separates_a_wall_from_a_room(room_frames, wall_frames):
    from iglnav_geo.odometry.kiss import depth_to_points

    c_wall = geometry_conditioning(depth_to_points(wall_frames[3].depth, CAM)[1], stride=2)
    c_room = geometry_conditioning(depth_to_points(room_frames[3].depth, CAM)[1], stride=2)
    assert c_wall < 0.01 < 0.05 < c_room


def test_skipped_frames_are_reported_not_silent(room_frames):
    """A gap in the recording (half the path missing between two frames) must show up in the health."""
    frames = room_frames[:10] + room_frames[30:]
    res = run_odometry(frames, "kiss-icp", _cfg(voxel_size=0.04))
    h = res.health[10]
    assert h.status != "ok"
    assert {"motion_jump", "fast_motion", "low_overlap"} & set(h.reasons)
    assert all(x.status == "ok" for x in res.health[1:10])


def test_bad_method_and_empty_input():
    from iglnav_geo.errors import ConfigError, DataError

    with pytest.raises(ConfigError):
        run_odometry([], "orb-slam")
    with pytest.raises(DataError):
        run_odometry([], "kiss-icp")


def test_config_round_trip():
    cfg = OdometryConfig()
    cfg.kiss.voxel_size = 0.07
    d = cfg.to_dict()
    back = OdometryConfig.from_dict(d)
    assert back.kiss.voxel_size == 0.07 and back.rgbd.iterations == cfg.rgbd.iterations
    from iglnav_geo.errors import ConfigError

    with pytest.raises(ConfigError):
        OdometryConfig.from_dict({"kiss": {"voxel": 1}})


@pytest.mark.shared_data
def test_kiss_icp_on_real_7scenes_frames():
    from iglnav_geo.data import open_dataset

    ds = open_dataset(shared_path("7scenes-redkitchen"))[0:40]
    res = run_odometry(ds, "kiss-icp")
    gt = ds.poses()
    assert ate_rmse(res.poses, gt) < 0.02
    assert rpe(res.poses, gt, 1) < 0.01
    assert res.health_summary()["lost"] == 0


@pytest.mark.shared_data
def test_gaps_in_real_3dmatch_frames_are_reported():
    """3DMatch frames 0, 1, 2, 116, 422: consecutive frames track, the two jumps must be flagged, not hidden."""
    from iglnav_geo.data import open_dataset

    ds = open_dataset(shared_path("3dmatch-seq01"))
    assert len(ds) == 5
    res = run_odometry(ds, "kiss-icp")
    st = [h.status for h in res.health]
    assert st[:3] == ["ok", "ok", "ok"]
    assert st[3] == "lost" and st[4] != "ok"
    assert "low_overlap" in res.health[3].reasons
    s = res.health_summary()
    assert s["stretches"] == [{"first": int(ds.indices()[3]), "last": int(ds.indices()[4]), "status": "lost"}]
    gt = ds.poses()
    err = np.linalg.norm((gt[0] @ res.poses[2])[:3, 3] - gt[2][:3, 3])
    assert err < 0.05

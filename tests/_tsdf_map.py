"""The geometric Gaussian initialisation the real-data render tests share (not a test module): RGB-D frames fused
in a TSDF, its surface points as flat discs."""
from __future__ import annotations

import numpy as np

VOXEL = 0.01                                 # TSDF voxel (metres)


def gaussians_from_frames(frames, voxel=VOXEL, opacity=0.95, flatness=0.15, max_depth=4.0):
    """A geometric initialisation: the frames' back-projected depth fused in a TSDF (Open3D VoxelBlockGrid), its
    surface points as flat discs across the estimated normal (in-plane scale 0.6 voxel), their fused pixel colour,
    high opacity. (Stacking every frame's back-projected pixels unfused puts the first hit of many noisy layers in
    front of the surface: measured, it biased the rendered depth by 1.5-3 cm towards the camera.)"""
    import open3d as o3d

    from iglnav_geo.gaussians.types import Gaussians
    from iglnav_geo.geometry.se3 import quat_wxyz_from_z_axis

    dev = o3d.core.Device("CPU:0")
    f32 = o3d.core.float32
    vbg = o3d.t.geometry.VoxelBlockGrid(attr_names=("tsdf", "weight", "color"), attr_dtypes=(f32, f32, f32),
                                        attr_channels=((1), (1), (3)), voxel_size=voxel, block_resolution=16,
                                        block_count=40000, device=dev)
    for f in frames:
        K = o3d.core.Tensor(f.camera.K, o3d.core.float64)
        ext = o3d.core.Tensor(np.linalg.inv(f.T_world_cam), o3d.core.float64)
        dimg = o3d.t.geometry.Image(o3d.core.Tensor(np.ascontiguousarray(f.depth, dtype=np.float32)))
        cimg = o3d.t.geometry.Image(o3d.core.Tensor(f.rgb.astype(np.float32) / 255.0))
        blocks = vbg.compute_unique_block_coordinates(dimg, K, ext, 1.0, max_depth)
        vbg.integrate(blocks, dimg, cimg, K, K, ext, 1.0, max_depth)
    pcd = vbg.extract_point_cloud(weight_threshold=3.0)
    pcd.estimate_normals(max_nn=20, radius=4 * voxel)
    p = pcd.point.positions.numpy().astype(np.float64)
    rgb = np.clip(pcd.point.colors.numpy().astype(np.float64), 0, 1)
    n = pcd.point.normals.numpy().astype(np.float64)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    n[n[:, 2] < 0] *= -1                                         # discs are symmetric: keep n_z >= 0
    q = quat_wxyz_from_z_axis(n)                                 # the discs' local z along n
    m = len(p)
    r = np.full(m, 0.6 * voxel)
    return Gaussians.from_rgb(p.astype(np.float32), q.astype(np.float32),
                              np.stack([r, r, flatness * r], 1).astype(np.float32), np.full(m, opacity, np.float32),
                              rgb.astype(np.float32))


def downsample(frame, cam):
    import cv2

    rgb = cv2.resize(frame.rgb, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
    depth = cv2.resize(frame.depth, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST)
    return rgb, depth


def psnr(a, b):
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 10 * np.log10(1.0 / max(mse, 1e-12))


def perturbations(n, seed=5):
    """``n`` tangent perturbations (rho, phi) of exactly 10 cm and 5 deg in random directions."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        xi = rng.normal(size=6)
        xi[:3] *= 0.10 / np.linalg.norm(xi[:3])
        xi[3:] *= np.deg2rad(5.0) / np.linalg.norm(xi[3:])
        out.append(xi)
    return out

"""A start from geometry alone: the goal's depth registered to the map's surface around the start, with no
feature matches (for a start too far off for the renders to match the photo).

The goal's depth points (placed at the start pose) and the map's disc centres inside the start's view widened on
every side are downsampled to ``voxel_m``; FPFH descriptors (Rusu et al. 2009) pair them, a RANSAC over those
pairs (edge-length and distance checks) gives a rigid move, and point-to-plane ICP refines it. The answer is only
a start: the matching loop must confirm it (its accept gates, the dense stage).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera


@dataclass
class GeometryStart:
    """``geometry_start``'s output: the pose (None when the registration is not trusted), why not, and its
    numbers (``fitness``: fraction of goal points within the inlier distance after ICP; ``rmse_m``; the move
    from the start)."""

    T: Optional[np.ndarray]
    reason: str
    fitness: float = 0.0
    rmse_m: float = math.nan
    moved_m: float = math.nan
    moved_deg: float = math.nan
    goal_points: int = 0
    map_points: int = 0


def _cloud(points: np.ndarray, voxel: float, normals: Optional[np.ndarray] = None):
    """An Open3D cloud of ``points`` downsampled to ``voxel``, with normals and FPFH features."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, np.float64))
    pc = pc.voxel_down_sample(voxel)
    if normals is None or not pc.has_normals():
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel, max_nn=30))
    f = o3d.pipelines.registration.compute_fpfh_feature(
        pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel, max_nn=100))
    return pc, f


def geometry_start(gaussians, depth: np.ndarray, camera: Camera, T_start: np.ndarray, *, voxel_m: float = 0.05,
                   margin_deg: float = 25.0, max_move_m: float = 1.5, max_move_deg: float = 60.0,
                   min_fitness: float = 0.3, max_points: int = 60000, seed: int = 0) -> GeometryStart:
    """Register the goal depth (camera ``camera``) to the map's surface seen from ``T_start`` widened by
    ``margin_deg``: the registered pose, or None with the reason when too few points, the fitness is under
    ``min_fitness`` or the move from the start exceeds ``max_move_m`` / ``max_move_deg``."""
    import open3d as o3d

    from iglnav_geo.localize.icp import goal_cloud, map_points
    from iglnav_geo.localize.views import wide_camera

    reg = o3d.pipelines.registration
    T0 = np.asarray(T_start, np.float64)
    P = goal_cloud(depth, camera, 2)
    P = P[P[:, 2] < 6.0] @ T0[:3, :3].T + T0[:3, 3]
    M, N = map_points(gaussians, T0, wide_camera(camera, margin_deg) or camera, max_points, far=6.0, seed=seed)
    if len(P) < 200 or len(M) < 200:
        return GeometryStart(None, f"too few points to register ({len(P)} goal, {len(M)} map)", 0.0,
                             goal_points=len(P), map_points=len(M))
    src, fs = _cloud(P, voxel_m)
    dst, fd = _cloud(M, voxel_m, N)
    o3d.utility.random.seed(int(seed))
    dist = 1.5 * voxel_m
    level = o3d.utility.get_verbosity_level()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)   # library code does not print
    try:
        r = reg.registration_ransac_based_on_feature_matching(
            src, dst, fs, fd, True, dist, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
            reg.RANSACConvergenceCriteria(20000, 0.999))
    finally:
        o3d.utility.set_verbosity_level(level)
    fine = reg.registration_icp(src, dst, 0.5 * voxel_m, r.transformation,
                                reg.TransformationEstimationPointToPlane(),
                                reg.ICPConvergenceCriteria(max_iteration=30))
    T = np.asarray(fine.transformation) @ T0
    dt, dr = se3.pose_error(T, T0)
    out = GeometryStart(T, "", float(fine.fitness), float(fine.inlier_rmse), dt, math.degrees(dr),
                        len(src.points), len(dst.points))
    if fine.fitness < min_fitness:
        out.T, out.reason = None, f"registration fitness {fine.fitness:.2f} below {min_fitness}"
    elif dt > max_move_m or math.degrees(dr) > max_move_deg:
        out.T, out.reason = None, f"registration moved {dt:.2f} m / {math.degrees(dr):.1f} deg from the start"
    return out

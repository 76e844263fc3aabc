"""Keyframes and loop closures: what a keyframe keeps, loop candidates by appearance and distance, geometric
verification (PnP RANSAC on ORB matches, then point-to-plane ICP).

A keyframe keeps only what closing a loop needs (ORB keypoints with their camera-frame 3D points, the descriptors,
a pooled appearance vector, a small point cloud with normals, a small depth image for the overlap test): ~40-80 kB,
so thousands fit a fixed budget (:attr:`LoopConfig.max_keyframes_with_data`; beyond it the most redundant
keyframe drops its data and stays a pose-graph node only).

Appearance: the ORB descriptors of a keyframe pooled into one 256-dimensional vector (the frequency of each bit
over its descriptors, centred), compared by cosine similarity: a cheap global descriptor that ranks candidates
before the expensive pairwise matching (Hamming distance, Lowe ratio test).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.geometry.camera import Camera


@dataclass
class LoopConfig(ConfigBase):
    feature: str = "orb"              # "orb" (binary, Hamming) or "sift" (wider baselines; stored as uint8)
    n_features: int = 600             # keypoints per keyframe
    orb_scale: float = 1.0            # ORB on the frame resized by this factor
    fast_threshold: int = 10          # FAST corner threshold (OpenCV's default 20 finds little on weak texture)
    min_gap_keyframes: int = 6        # a candidate is at least this many keyframes older than the query
    radius_m: float = 1.0             # distance candidates: within this of the query's current estimate ...
    max_angle_rad: float = 1.2        # ... and viewing directions within this angle
    appearance_candidates: int = 2    # plus this many best by pooled appearance, anywhere
    max_candidates: int = 4           # verified per query at most
    min_similarity: float = 0.15      # pooled-descriptor cosine below which a candidate is not tried
    ratio: float = 0.8                # Lowe ratio test
    min_matches: int = 30             # ratio-test matches before PnP
    min_inliers: int = 25             # PnP RANSAC inliers
    pnp_reproj_px: float = 3.0        # PnP RANSAC inlier threshold (reprojection error, pixels)
    icp_voxel: float = 0.03           # keyframe cloud voxel (m)
    icp_max_dist: float = 0.05        # ICP correspondence distance (m)
    min_icp_fitness: float = 0.45     # fraction of the query's cloud with a correspondence
    max_icp_rmse: float = 0.02        # ICP inlier RMSE above this (metres): rejected
    max_pnp_icp_disagreement_m: float = 0.1  # ICP must stay this near the PnP pose (metres)
    sigma_rot: float = 0.01           # loop factor sigmas (rad, m) before the Huber kernel
    sigma_trans: float = 0.01         # (metres)
    max_keyframes_with_data: int = 400  # keyframes holding their images and clouds at most (count; ~60-100 kB each)


@dataclass
class Keyframe:
    id: int
    frame: int                 # position of the frame in the sequence
    uv: np.ndarray             # (N, 2) float32 keypoint pixels (full resolution)
    xyz: np.ndarray            # (N, 3) float32 camera-frame points of the keypoints (NaN: no depth)
    desc: np.ndarray           # (N, 32) uint8 ORB descriptors
    pooled: np.ndarray         # (256,) float32 unit vector
    cloud: np.ndarray          # (M, 3) float32 camera-frame points
    normals: np.ndarray        # (M, 3) float32
    small_depth: np.ndarray    # (h, w) float32 depth for the overlap test
    has_data: bool = True

    def drop_data(self) -> None:
        for name in ("uv", "xyz", "cloud", "normals"):
            setattr(self, name, np.zeros((0, getattr(self, name).shape[1]), np.float32))
        self.desc = np.zeros((0, self.desc.shape[1]), np.uint8)
        self.has_data = False

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in (self.uv, self.xyz, self.desc, self.pooled, self.cloud, self.normals,
                                          self.small_depth)))


def pooled_descriptor(desc: np.ndarray) -> np.ndarray:
    """``(N, 32)`` uint8 ORB descriptors -> ``(256,)`` unit vector of centred bit frequencies; ``(N, 128)`` SIFT
    -> ``(128,)`` unit vector of the centred mean descriptor."""
    if desc.shape[1] != 32:
        if len(desc) == 0:
            return np.zeros(desc.shape[1], np.float32)
        v = desc.astype(np.float32).mean(0)
        v -= v.mean()
        return (v / max(float(np.linalg.norm(v)), 1e-9)).astype(np.float32)
    if len(desc) == 0:
        return np.zeros(256, np.float32)
    bits = np.unpackbits(desc, axis=1).astype(np.float32)
    v = bits.mean(0) - 0.5
    return (v / max(float(np.linalg.norm(v)), 1e-9)).astype(np.float32)


def make_keyframe(kf_id: int, frame_pos: int, rgb: np.ndarray, depth: np.ndarray, camera: Camera,
                  cfg: LoopConfig, small_depth: np.ndarray) -> Keyframe:
    import cv2

    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    s = cfg.orb_scale
    if s != 1.0:
        grey = cv2.resize(grey, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    if cfg.feature == "sift":
        det = cv2.SIFT_create(nfeatures=cfg.n_features)
    else:
        det = cv2.ORB_create(nfeatures=cfg.n_features, fastThreshold=cfg.fast_threshold)
    kps, desc = det.detectAndCompute(grey, None)
    width = 128 if cfg.feature == "sift" else 32
    if desc is None or not kps:
        uv = np.zeros((0, 2), np.float32)
        desc = np.zeros((0, width), np.uint8)
    else:
        uv = (np.array([k.pt for k in kps], np.float32) / s).astype(np.float32)
        desc = np.clip(np.round(desc), 0, 255).astype(np.uint8)  # SIFT's values are 0..255 already
    h, w = depth.shape
    ui = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
    vi = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
    z = depth[vi, ui].astype(np.float64)
    xyz = np.full((len(uv), 3), np.nan, np.float32)
    ok = z > 0
    if ok.any():
        xyz[ok] = camera.backproject(uv[ok].astype(np.float64), z[ok]).astype(np.float32)
    cloud, normals = _cloud(depth, camera, cfg.icp_voxel)
    return Keyframe(kf_id, frame_pos, uv, xyz, desc, pooled_descriptor(desc), cloud, normals,
                    small_depth.astype(np.float32))


def _cloud(depth: np.ndarray, camera: Camera, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    import open3d as o3d

    st = 4
    d = depth[::st, ::st].astype(np.float64)
    fx, fy, cx, cy = camera.fx / st, camera.fy / st, camera.cx / st, camera.cy / st  # pixels 0, st, 2 st, ...
    v, u = np.nonzero(d > 0)
    z = d[v, u]
    pts = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], 1)
    if len(pts) < 10:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).voxel_down_sample(voxel)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=20))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    return np.asarray(pc.points, np.float32), np.asarray(pc.normals, np.float32)


def candidates(query: Keyframe, keyframes: list, poses: list, cfg: LoopConfig) -> list:
    """Keyframe ids to verify for ``query``: near in space (by the current estimates ``poses``) or similar in
    appearance, at least ``min_gap_keyframes`` older, best pooled similarity first."""
    from iglnav_geo.geometry.se3 import rotation_angle

    old = [k for k in keyframes if k.has_data and k.id <= query.id - cfg.min_gap_keyframes]
    if not old or not query.has_data:
        return []
    Tq = poses[query.id]
    sim = np.array([float(query.pooled @ k.pooled) for k in old])
    near = []
    for k, s in zip(old, sim):
        T = poses[k.id]
        d = float(np.linalg.norm(T[:3, 3] - Tq[:3, 3]))
        ang = float(rotation_angle(T[:3, :3].T @ Tq[:3, :3]))
        if d <= cfg.radius_m and ang <= cfg.max_angle_rad:
            near.append(k.id)
    order = np.argsort(-sim)
    by_app = [old[i].id for i in order[:cfg.appearance_candidates]]
    score = {k.id: s for k, s in zip(old, sim)}
    ids = sorted(set(near) | set(by_app), key=lambda i: -score[i])
    return [i for i in ids if score[i] >= cfg.min_similarity][:cfg.max_candidates]


def verify(query: Keyframe, cand: Keyframe, camera: Camera, cfg: LoopConfig,
           T_guess: Optional[np.ndarray] = None) -> tuple[Optional[np.ndarray], dict]:
    """Relative pose ``T_cand_query`` (4x4) if the two keyframes see the same place, else ``None``; and the
    evidence (matches, PnP inliers, ICP fitness and RMSE, or why it failed).

    ORB matches (ratio test) give 3D (candidate) - 2D (query) pairs for PnP RANSAC; the PnP pose seeds a
    point-to-plane ICP of the query cloud onto the candidate cloud, which must agree and fit well.
    """
    import cv2

    from iglnav_geo.localize.pnp import solve_pnp

    info: dict = {"candidate": cand.id}
    if len(query.desc) < cfg.min_matches or len(cand.desc) < cfg.min_matches:
        info["reason"] = "few_features"
        return None, info
    bf = cv2.BFMatcher(cv2.NORM_HAMMING if query.desc.shape[1] == 32 else cv2.NORM_L2)
    if query.desc.shape[1] == 32:
        knn = bf.knnMatch(query.desc, cand.desc, k=2)
    else:
        knn = bf.knnMatch(query.desc.astype(np.float32), cand.desc.astype(np.float32), k=2)
    pairs = [(m.queryIdx, m.trainIdx) for m, *rest in (x for x in knn if len(x) >= 1)
             if not rest or m.distance < cfg.ratio * rest[0].distance]
    pairs = [(q, c) for q, c in pairs if np.isfinite(cand.xyz[c]).all()]
    info["matches"] = len(pairs)
    if len(pairs) < cfg.min_matches:
        info["reason"] = "few_matches"
        return None, info
    qi, ci = np.array(pairs).T
    obj = cand.xyz[ci].astype(np.float64)
    img = query.uv[qi].astype(np.float64)
    pnp = solve_pnp(img, obj, camera, cfg.pnp_reproj_px, solver="epnp", iterations=200, confidence=0.999,
                    refine=False)
    n_inl = 0 if pnp is None else pnp.n_inliers
    info["pnp_inliers"] = n_inl
    if pnp is None or n_inl < cfg.min_inliers:
        info["reason"] = "few_pnp_inliers"
        return None, info
    T_pnp = pnp.T_world_cam  # T_cand_query: the candidate's points are the "world"
    T, fit, rmse = icp_point_to_plane(query.cloud, cand.cloud, cand.normals, T_pnp, cfg.icp_max_dist)
    info.update(icp_fitness=fit, icp_rmse_m=rmse)
    dis = float(np.linalg.norm(T[:3, 3] - T_pnp[:3, 3]))
    info["pnp_icp_disagreement_m"] = dis
    if fit < cfg.min_icp_fitness or rmse > cfg.max_icp_rmse or dis > cfg.max_pnp_icp_disagreement_m:
        info["reason"] = "icp_rejected"
        return None, info
    info["reason"] = "verified"
    return T, info


def icp_point_to_plane(src: np.ndarray, tgt: np.ndarray, tgt_normals: np.ndarray, T_init: np.ndarray,
                       max_dist: float) -> tuple[np.ndarray, float, float]:
    """Open3D point-to-plane ICP (Tukey-robust) of ``src`` onto ``tgt``, coarse (2 x ``max_dist``) then fine.
    Returns ``(T_tgt_src, fitness, inlier RMSE m)``."""
    import open3d as o3d

    if len(src) < 50 or len(tgt) < 50:
        return np.asarray(T_init, np.float64), 0.0, float("inf")
    reg = o3d.pipelines.registration
    s = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src.astype(np.float64)))
    t = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt.astype(np.float64)))
    t.normals = o3d.utility.Vector3dVector(tgt_normals.astype(np.float64))
    T = np.asarray(T_init, np.float64)
    res = None
    for d in (2 * max_dist, max_dist):
        est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=d))
        res = reg.registration_icp(s, t, d, T, est, reg.ICPConvergenceCriteria(max_iteration=30))
        T = np.array(res.transformation, np.float64)
    return T, float(res.fitness), float(res.inlier_rmse) if res.fitness > 0 else float("inf")


def enforce_budget(keyframes: list, poses: list, cfg: LoopConfig) -> int:
    """Drop the data of the most redundant keyframes (nearest to another kept keyframe in position) until at most
    ``max_keyframes_with_data`` hold data; the newest ``min_gap_keyframes`` are never dropped. Returns how many."""
    kept = [k for k in keyframes if k.has_data]
    n_drop = len(kept) - cfg.max_keyframes_with_data
    if n_drop <= 0:
        return 0
    cand = kept[:-cfg.min_gap_keyframes] if cfg.min_gap_keyframes else kept
    P = np.array([poses[k.id][:3, 3] for k in kept])
    D = np.linalg.norm(P[:, None] - P[None], axis=-1)
    np.fill_diagonal(D, np.inf)
    nearest = D.min(1)[:len(cand)]
    for i in np.argsort(nearest)[:n_drop]:
        cand[i].drop_data()
    return int(n_drop)

"""Dense last stage of the fine localizer: point-to-plane ICP of the goal's depth against the map's surface.

The map's surface near a pose is its Gaussians' centres with their disc normals (:func:`map_points`); each sample
is projected into the goal camera at the estimate ``T`` and the goal pixel it lands on is its partner, residual
``n . (T p - m)`` (:func:`icp_to_map`). The sparse 3D pairs of the feature matches join the same Gauss-Newton
solve as point-to-point terms (weight ``pair_weight``): they hold the pose along directions a few planes leave
free. Robust: Huber weights (``sigma_m``, metres) and a distance gate that shrinks over the iterations. Numpy only.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera


def goal_cloud(depth: np.ndarray, camera: Camera, stride: int = 2) -> np.ndarray:
    """The goal's depth pixels (every ``stride``-th row / column, depth > 0) as camera-frame points (N, 3)."""
    d = np.asarray(depth, np.float64)
    v, u = np.mgrid[0:d.shape[0]:stride, 0:d.shape[1]:stride]
    z = d[v, u]
    ok = z > 0
    uv = np.stack([u[ok], v[ok]], 1).astype(np.float64)
    return camera.backproject(uv, z[ok])


def _gauss_newton_step(H: np.ndarray, g: np.ndarray, T: np.ndarray):
    """Solve the 6x6 normal equations and apply the step on the left: ``(T_new, (|rho| m, |phi| rad))``, or None
    when they are singular."""
    try:
        delta = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
    except np.linalg.LinAlgError:
        return None
    return se3.se3_exp(delta) @ T, (float(np.linalg.norm(delta[:3])), float(np.linalg.norm(delta[3:])))


def _add_pair_terms(H: np.ndarray, g: np.ndarray, pair_P: np.ndarray, pair_Q: np.ndarray, R: np.ndarray,
                    t: np.ndarray, weight: float, sigma_m: float) -> None:
    """Add the matched 3D pairs' point-to-point terms (Huber at ``sigma_m``, each as heavy as ``weight`` plane
    residuals: the pairs hold the directions the planes leave free) to the normal equations ``H``, ``g`` in
    place. Residual ``e(rho, phi) = e + rho + phi x p = e + rho - hat(p) phi`` for ``p = R P + t``."""
    pp = pair_P @ R.T + t
    e = pp - pair_Q
    wp = weight * np.minimum(1.0, sigma_m / np.maximum(np.linalg.norm(e, axis=1), 1e-12))
    for k in range(3):
        Jk = np.zeros((len(pp), 6))
        Jk[:, k] = 1.0
        Jk[:, 3:] = _hat_row(pp, k)
        H += (Jk * wp[:, None]).T @ Jk
        g += (Jk * wp[:, None]).T @ e[:, k]


def _hat_row(p: np.ndarray, k: int) -> np.ndarray:
    """Row ``k`` of ``-hat(p)`` for each point (N, 3): d (phi x p)_k / d phi."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    zero = np.zeros_like(x)
    if k == 0:
        return np.stack([zero, z, -y], 1)
    if k == 1:
        return np.stack([-z, zero, x], 1)
    return np.stack([y, -x, zero], 1)


def map_points(gaussians, T_world_cam: np.ndarray, camera: Camera, max_points: int = 30000, near: float = 0.1,
               far: float = 8.0, margin_px: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The map's surface samples seen by ``camera`` at ``T_world_cam``: the Gaussian means (world) inside the view
    and their normals (each disc's local z, the axis of its smallest scale, turned to face the camera); at most
    ``max_points`` of them (a seeded random subset)."""
    means = as_float32(gaussians.means)
    T = np.asarray(T_world_cam, np.float64)
    c = (means - T[:3, 3].astype(np.float32)) @ T[:3, :3].astype(np.float32)
    uv, z = camera.project(c)
    ok = (z > near) & (z < far) & camera.in_image(uv, margin_px)
    idx = np.flatnonzero(ok)
    if len(idx) > max_points:
        idx = np.sort(np.random.default_rng(seed).choice(idx, max_points, replace=False))
    q = as_float32(gaussians.quats)[idx].astype(np.float64)
    s = as_float32(gaussians.scales)[idx]
    R = se3.quat_wxyz_to_rot(q)
    k = np.argmin(s, axis=1)
    n = R[np.arange(len(idx)), :, k]
    view = means[idx] - T[:3, 3]
    n[(n * view).sum(1) > 0] *= -1.0
    return means[idx].astype(np.float64), n


def as_float32(a) -> np.ndarray:
    """A float32 numpy view (no copy for CPU float32 torch tensors)."""
    a = a.detach().cpu().numpy() if hasattr(a, "detach") else np.asarray(a)
    return a if a.dtype == np.float32 else a.astype(np.float32)


def icp_to_map(depth: np.ndarray, camera: Camera, M: np.ndarray, N: np.ndarray, T_init: np.ndarray, *,
               iterations: int = 15, sigma_m: float = 0.01, max_dist_m: tuple[float, float] = (0.05, 0.015),
               pair_P: Optional[np.ndarray] = None, pair_Q: Optional[np.ndarray] = None, pair_weight: float = 0.0,
               pair_sigma_m: float = 0.02, converge_m: float = 1e-4,
               converge_rad: float = 1e-4) -> tuple[np.ndarray, dict]:
    """Point-to-plane ICP of the goal depth image against map surface samples ``M`` / normals ``N`` (world), no
    rendering: each sample is projected into the goal camera at the estimate, and the goal pixel it lands on
    (nearest, depth > 0) is its partner; residual ``n . (T p - m)``. Against the samples themselves, not a render:
    the rendered depth of overlapping opaque discs is the nearest layer's, biased towards the camera (measured
    1.3 cm on 7-Scenes), while the discs' planes spread on both sides of the surface. Returns (T, info)
    (``inlier_fraction``: of the samples that land on goal depth, those within the gate)."""
    T = np.asarray(T_init, np.float64).copy()
    d = np.asarray(depth, np.float64)
    h, w = d.shape
    use_pairs = pair_P is not None and pair_weight > 0 and len(pair_P) > 0
    info: dict = {"iterations": 0}
    n_it = max(1, int(iterations))
    for it in range(n_it):
        gate = max_dist_m[0] + (max_dist_m[1] - max_dist_m[0]) * (it / max(1, n_it - 1))
        R, t = T[:3, :3], T[:3, 3]
        c = (M - t) @ R
        uv, z = camera.project(c)
        iu = np.rint(uv[:, 0]).astype(int)
        iv = np.rint(uv[:, 1]).astype(int)
        ok = (z > 0) & (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        idx = np.flatnonzero(ok)
        zg = d[iv[idx], iu[idx]]
        idx, zg = idx[zg > 0], zg[zg > 0]
        p = camera.backproject(np.stack([iu[idx], iv[idx]], 1).astype(np.float64), zg) @ R.T + t
        m, n = M[idx], N[idx]
        dist = np.linalg.norm(p - m, axis=1)
        # the goal ray should see the disc's front: its normal faces the goal camera
        front = ((t - m) * n).sum(1) > 0.0
        # the gate: 3 x the median distance of the pairs within the first gate, between the last and the first
        # gate (a fixed shrinking gate can drop a whole plane that is still off and lock in the slide)
        near = dist[front & (dist < max_dist_m[0])]
        if len(near):
            gate = float(np.clip(3.0 * np.median(near), max_dist_m[1], max(gate, max_dist_m[1])))
        keep = (dist < gate) & front
        n_seen = len(p)
        p, m, n = p[keep], m[keep], n[keep]
        if len(p) < 30:
            info.update({"iterations": it, "correspondences": int(len(p)), "failed": "too few correspondences"})
            return T, info
        r = ((p - m) * n).sum(1)
        wgt = np.minimum(1.0, sigma_m / np.maximum(np.abs(r), 1e-12))
        J = np.hstack([n, np.cross(p, n)])
        Hg = (J * wgt[:, None]).T @ J
        H = Hg.copy()
        g = (J * wgt[:, None]).T @ r
        if use_pairs:
            _add_pair_terms(H, g, pair_P, pair_Q, R, t, pair_weight * (sigma_m / pair_sigma_m) ** 2, pair_sigma_m)
        step = _gauss_newton_step(H, g, T)
        if step is None:
            info.update({"iterations": it, "failed": "singular normal equations"})
            return T, info
        T, last = step
        info.update({"iterations": it + 1, "correspondences": int(len(p)), "gate_m": gate,
                     "inlier_fraction": float(len(p) / max(1, n_seen)),
                     "median_residual_m": float(np.median(np.abs(r))),
                     "min_eigenvalue": float(np.linalg.eigvalsh(Hg / max(1, len(p)))[0]),
                     "last_step_m": last[0], "last_step_deg": math.degrees(last[1])})
        if last[0] < converge_m and last[1] < converge_rad and it >= 2:
            break
    return T, info

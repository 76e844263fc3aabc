"""Dense last stage of the fine localizer: point-to-plane ICP of the goal's depth cloud against a rendered depth map.

The rendered depth at a pose ``T_r`` is a surface (world points and normals on the render's pixel grid); a goal
point ``p`` (goal camera frame) at the estimate ``T`` is associated projectively (``T p`` projected into the render
camera, nearest pixel) and contributes ``n . (T p - q)``. Optional terms in the same Gauss-Newton solve:
  - the sparse 3D pairs of the feature matches (point-to-point, weight ``pair_weight``), which hold the pose along
    directions a few planes leave free;
  - a colour term (``colour_weight``): the goal pixel's intensity against the render's at the projected point,
    with the render's image gradient (a direct alignment on the same association).
Robust: Huber weights (``sigma_m``, in metres, for the geometric term) and a distance gate that shrinks over the
iterations. Everything is numpy; a render is reused for all iterations (projective association works from any
pose near the render's).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera


@dataclass
class Surface:
    """A rendered depth map as a surface: ``points`` / ``normals`` (H, W, 3) world, ``valid`` (H, W), the render
    pose ``T`` (4, 4), the camera, and optionally the render's grey image ``grey`` (H, W) float in [0, 1] with its
    gradients ``gu``, ``gv`` (per pixel)."""

    points: np.ndarray
    normals: np.ndarray
    valid: np.ndarray
    T: np.ndarray
    camera: Camera
    grey: Optional[np.ndarray] = None
    gu: Optional[np.ndarray] = None
    gv: Optional[np.ndarray] = None


def surface_from_depth(depth: np.ndarray, camera: Camera, T_world_cam: np.ndarray, max_jump_m: float = 0.05,
                       rgb: Optional[np.ndarray] = None) -> Surface:
    """World points and normals of a depth map (0 = invalid): normals from central differences, invalid where a
    neighbour is missing or the depth jumps more than ``max_jump_m`` (an occlusion edge)."""
    d = np.asarray(depth, np.float64)
    pc = camera.backproject_depth(d)
    valid = d > 0
    v = np.zeros_like(valid)
    v[1:-1, 1:-1] = (valid[1:-1, 1:-1] & valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1] & valid[:-2, 1:-1])
    du = pc[1:-1, 2:] - pc[1:-1, :-2]
    dv = pc[2:, 1:-1] - pc[:-2, 1:-1]
    jump = np.maximum(np.abs(du[..., 2]), np.abs(dv[..., 2]))
    v[1:-1, 1:-1] &= jump <= 2 * max_jump_m
    n = np.zeros_like(pc)
    n[1:-1, 1:-1] = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1)
    v &= norm > 1e-12
    n = n / np.maximum(norm, 1e-12)[..., None]
    # face the camera
    flip = (n * pc).sum(-1) > 0
    n[flip] *= -1.0
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    pw = pc @ R.T + t
    nw = n @ R.T
    grey = gu = gv = None
    if rgb is not None:
        grey = _grey(rgb)
        gu, gv = _gradients(grey)
    return Surface(pw, nw, v, np.asarray(T_world_cam, np.float64), camera, grey, gu, gv)


def _grey(rgb: np.ndarray) -> np.ndarray:
    a = np.asarray(rgb)
    a = a.astype(np.float64) / (255.0 if a.dtype == np.uint8 else 1.0)
    return a @ np.array([0.299, 0.587, 0.114]) if a.ndim == 3 else a


def _gradients(grey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gu = np.zeros_like(grey)
    gv = np.zeros_like(grey)
    gu[:, 1:-1] = 0.5 * (grey[:, 2:] - grey[:, :-2])
    gv[1:-1] = 0.5 * (grey[2:] - grey[:-2])
    return gu, gv


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    h, w = img.shape
    u = np.clip(u, 0, w - 1.001)
    v = np.clip(v, 0, h - 1.001)
    u0 = np.floor(u).astype(int)
    v0 = np.floor(v).astype(int)
    a, b = u - u0, v - v0
    return ((1 - a) * (1 - b) * img[v0, u0] + a * (1 - b) * img[v0, u0 + 1] + (1 - a) * b * img[v0 + 1, u0]
            + a * b * img[v0 + 1, u0 + 1])


def goal_cloud(depth: np.ndarray, camera: Camera, stride: int = 2, rgb: Optional[np.ndarray] = None):
    """The goal's depth pixels (every ``stride``-th row / column, depth > 0) as camera-frame points (N, 3), and
    their grey values (N,) when ``rgb`` is given."""
    d = np.asarray(depth, np.float64)
    v, u = np.mgrid[0:d.shape[0]:stride, 0:d.shape[1]:stride]
    z = d[v, u]
    ok = z > 0
    uv = np.stack([u[ok], v[ok]], 1).astype(np.float64)
    P = camera.backproject(uv, z[ok])
    g = None if rgb is None else _grey(rgb)[v[ok], u[ok]]
    return P, g


def icp(P: np.ndarray, surf: Surface, T_init: np.ndarray, *, iterations: int = 12, sigma_m: float = 0.01,
        max_dist_m: tuple[float, float] = (0.05, 0.015), pair_P: Optional[np.ndarray] = None,
        pair_Q: Optional[np.ndarray] = None, pair_weight: float = 0.0, pair_sigma_m: float = 0.02,
        grey: Optional[np.ndarray] = None, colour_weight: float = 0.0, colour_sigma: float = 0.05,
        converge_m: float = 1e-4, converge_rad: float = 1e-4) -> tuple[np.ndarray, dict]:
    """Point-to-plane ICP of the goal points ``P`` (goal camera frame) against ``surf`` from ``T_init``
    (T_world_goal). Optional point-to-point ``pair_P`` -> ``pair_Q`` (goal frame -> world) and colour terms (``grey``:
    the goal points' intensities). Returns (T, info) with ``info``: iterations, correspondences, inlier fraction
    (of the goal points: associated within the final gate), median |point-to-plane| residual (m), the smallest
    eigenvalue of the geometric normal matrix per point (a degeneracy measure) and the last step."""
    T = np.asarray(T_init, np.float64).copy()
    cam = surf.camera
    Rr, tr = surf.T[:3, :3], surf.T[:3, 3]
    h, w = surf.valid.shape
    use_pairs = pair_P is not None and pair_weight > 0 and len(pair_P) > 0
    use_col = grey is not None and colour_weight > 0 and surf.grey is not None
    info: dict = {"iterations": 0}
    n_it = max(1, int(iterations))
    last = (0.0, 0.0)
    for it in range(n_it):
        gate = max_dist_m[0] + (max_dist_m[1] - max_dist_m[0]) * (it / max(1, n_it - 1))
        R, t = T[:3, :3], T[:3, 3]
        pw = P @ R.T + t
        c = (pw - tr) @ Rr
        uv, z = cam.project(c)
        iu = np.rint(uv[:, 0]).astype(int)
        iv = np.rint(uv[:, 1]).astype(int)
        ok = (z > 0) & (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        idx = np.flatnonzero(ok)
        ok2 = surf.valid[iv[idx], iu[idx]]
        idx = idx[ok2]
        q = surf.points[iv[idx], iu[idx]]
        n = surf.normals[iv[idx], iu[idx]]
        p = pw[idx]
        dist = np.linalg.norm(p - q, axis=1)
        keep = dist < gate
        idx, q, n, p = idx[keep], q[keep], n[keep], p[keep]
        if len(idx) < 30:
            info.update({"iterations": it, "correspondences": int(len(idx)), "failed": "too few correspondences"})
            return T, info
        r = ((p - q) * n).sum(1)
        wgt = np.minimum(1.0, sigma_m / np.maximum(np.abs(r), 1e-12))   # Huber at sigma_m
        J = np.hstack([n, np.cross(p, n)])                               # d r / d (rho, phi), left perturbation
        H = (J * wgt[:, None]).T @ J
        g = (J * wgt[:, None]).T @ r
        Hg = H.copy()
        if use_pairs:
            _add_pair_terms(H, g, pair_P, pair_Q, R, t, pair_weight * (sigma_m / pair_sigma_m) ** 2, pair_sigma_m)
        if use_col:
            cc = c[idx]
            uu, vv = uv[idx, 0], uv[idx, 1]
            Ir = _bilinear(surf.grey, uu, vv)
            gu = _bilinear(surf.gu, uu, vv)
            gv = _bilinear(surf.gv, uu, vv)
            rc = grey[idx] - Ir
            # d(u, v)/d c, then d c / d(rho, phi) = Rr^T [I, -hat(pw)]
            zc = cc[:, 2]
            du = np.stack([cam.fx / zc, np.zeros_like(zc), -cam.fx * cc[:, 0] / zc ** 2], 1)
            dv = np.stack([np.zeros_like(zc), cam.fy / zc, -cam.fy * cc[:, 1] / zc ** 2], 1)
            dI_dc = gu[:, None] * du + gv[:, None] * dv                   # (N, 3) in the render camera frame
            dI_dw = dI_dc @ Rr.T                                          # w.r.t. the world point
            Jc = -np.hstack([dI_dw, np.cross(p, dI_dw)])                  # r = Ig - Ir(w): dr = -dI
            wc = colour_weight * (sigma_m / colour_sigma) ** 2 * np.minimum(
                1.0, colour_sigma / np.maximum(np.abs(rc), 1e-12))
            H += (Jc * wc[:, None]).T @ Jc
            g += (Jc * wc[:, None]).T @ rc
        step = _gauss_newton_step(H, g, T)
        if step is None:
            info.update({"iterations": it, "failed": "singular normal equations"})
            return T, info
        T, last = step
        info.update({"iterations": it + 1, "correspondences": int(len(idx)), "gate_m": gate,
                     "inlier_fraction": float(len(idx) / max(1, len(P))),
                     "median_residual_m": float(np.median(np.abs(r))),
                     "min_eigenvalue": float(np.linalg.eigvalsh(Hg / max(1, len(idx)))[0]),
                     "last_step_m": last[0], "last_step_deg": math.degrees(last[1])})
        if last[0] < converge_m and last[1] < converge_rad and it >= 2:
            break
    return T, info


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
    means = _np32(gaussians.means)
    T = np.asarray(T_world_cam, np.float64)
    c = (means - T[:3, 3].astype(np.float32)) @ T[:3, :3].astype(np.float32)
    uv, z = camera.project(c)
    ok = (z > near) & (z < far) & camera.in_image(uv, margin_px)
    idx = np.flatnonzero(ok)
    if len(idx) > max_points:
        idx = np.sort(np.random.default_rng(seed).choice(idx, max_points, replace=False))
    q = _np32(gaussians.quats)[idx].astype(np.float64)
    s = _np32(gaussians.scales)[idx]
    R = se3.quat_wxyz_to_rot(q)
    k = np.argmin(s, axis=1)
    n = R[np.arange(len(idx)), :, k]
    view = means[idx] - T[:3, 3]
    n[(n * view).sum(1) > 0] *= -1.0
    return means[idx].astype(np.float64), n


def _np32(a) -> np.ndarray:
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
    1.3 cm on 7-Scenes), while the discs' planes spread on both sides of the surface. Returns (T, info) as
    :func:`icp` (``inlier_fraction``: of the samples that land on goal depth, those within the gate)."""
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

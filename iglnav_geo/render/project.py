"""EWA projection of 3D Gaussians into a pinhole camera (pure torch, differentiable), SH colour, tile binning.

Conventions: camera frame OpenCV (x right, y down, z forward), pixel centres at integer coordinates, pose
``T_world_cam`` camera-to-world. The pose may be perturbed on the right, ``T = T_world_cam @ exp(pose_delta)`` with
``pose_delta = (rho, phi)`` (the :mod:`iglnav_geo.geometry.se3` convention): gradients w.r.t. ``pose_delta`` at zero
are the pose gradient in the tangent space at the current estimate.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import math

import numpy as np
import torch

from iglnav_geo.geometry import se3_torch
from iglnav_geo.geometry.sh import SH_C0, SH_C1, SH_C2, SH_C3

TILE = 16            # screen tile size (pixels)
EPS2D = 0.3          # low-pass dilation added to the 2D covariance (pixels^2), as in 3DGS
ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.999
T_MIN = 1e-4         # stop compositing when the transmittance would fall to or below this


# ---------------------------------------------------------------------------------------------------- pose
def world_to_cam(T_world_cam: torch.Tensor, pose_delta: Optional[torch.Tensor] = None):
    """(R_cw (3, 3), t_cw (3,), cam centre (3,)) of the (perturbed) pose ``T_world_cam @ exp(pose_delta)``."""
    T = T_world_cam
    if pose_delta is not None:
        T = se3_torch.perturb(T, pose_delta.to(T.dtype))
    R_wc, t_wc = T[:3, :3], T[:3, 3]
    R_cw = R_wc.transpose(0, 1)
    return R_cw, -(R_cw @ t_wc), t_wc


# ---------------------------------------------------------------------------------------------------- colour
def eval_sh(sh: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """SH (N, K, 3) (K = 1, 4, 9 or 16) at unit view directions (N, 3) -> colour (N, 3) clamped at >= 0.

    Uses the degree ``sqrt(K) - 1`` (capped at 3); rgb = 0.5 + sum_k c_k Y_k, as the reference 3DGS code.
    """
    k = sh.shape[1]
    res = SH_C0 * sh[:, 0]
    if k >= 4:
        x, y, z = dirs[:, 0:1], dirs[:, 1:2], dirs[:, 2:3]
        res = res - SH_C1 * y * sh[:, 1] + SH_C1 * z * sh[:, 2] - SH_C1 * x * sh[:, 3]
        if k >= 9:
            xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
            res = (res + SH_C2[0] * xy * sh[:, 4] + SH_C2[1] * yz * sh[:, 5]
                   + SH_C2[2] * (2 * zz - xx - yy) * sh[:, 6] + SH_C2[3] * xz * sh[:, 7]
                   + SH_C2[4] * (xx - yy) * sh[:, 8])
            if k >= 16:
                res = (res + SH_C3[0] * y * (3 * xx - yy) * sh[:, 9] + SH_C3[1] * xy * z * sh[:, 10]
                       + SH_C3[2] * y * (4 * zz - xx - yy) * sh[:, 11]
                       + SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy) * sh[:, 12]
                       + SH_C3[4] * x * (4 * zz - xx - yy) * sh[:, 13]
                       + SH_C3[5] * z * (xx - yy) * sh[:, 14] + SH_C3[6] * x * (xx - 3 * yy) * sh[:, 15])
    return (res + 0.5).clamp_min(0.0)


# ---------------------------------------------------------------------------------------------------- projection
@dataclass
class Projected:
    """Gaussians that survive culling (M of them), in depth-independent order of ``ids``."""
    ids: torch.Tensor        # (M,) long, rows of the input Gaussians
    means2d: torch.Tensor    # (M, 2) pixel coordinates (u, v)
    conics: torch.Tensor     # (M, 3) inverse 2D covariance (a, b, c) of [[a, b], [b, c]]
    depths: torch.Tensor     # (M,) camera z, metres
    radii: np.ndarray        # (M,) int32 screen radius (pixels) where alpha falls below 1/255
    dirs: torch.Tensor       # (M, 3) unit view directions (world) for SH
    depth_slopes: Optional[torch.Tensor] = None   # (M, 2) dz/du, dz/dv (metres per pixel) of the surface depth


def depth_slopes(p: torch.Tensor, Rc: torch.Tensor, scales: torch.Tensor, fx: float, fy: float,
                 cov2d: torch.Tensor) -> torch.Tensor:
    """Screen slopes (M, 2) of the *surface depth* of each Gaussian: the camera z, along each pixel's ray, of the
    point where the ray meets the Gaussian's density maximum, ``z(r) = r^T A mu / r^T A r`` (A the inverse 3D
    covariance, r = (x, y, 1)), linearised at the centre: ``dz/dx = -z^2 (A mu)_x / (mu^T A mu)``. For a flat
    Gaussian (a surfel) this is the ray-plane intersection, so a slanted surface renders at its true depth at
    every pixel and not at the depth of the discs' centres (which biases it towards the camera: the nearest disc
    of a pixel's footprint wins the compositing). The depth change across one sigma of the (dilated) footprint,
    ``sqrt(s^T Sigma_2d s)``, is capped at the largest scale: a Gaussian's own surface never changes more than
    that over one sigma; only the low-pass dilation of near edge-on Gaussians and the linearisation exceed it.

    p (M, 3) camera-frame centres, Rc (M, 3, 3) Gaussian axes in the camera frame (columns), scales (M, 3),
    cov2d (M, 3) the dilated screen covariance (a, b, c) of [[a, b], [b, c]].
    """
    l = torch.einsum("mij,mi->mj", Rc, p)                    # centre in the Gaussian's frame
    inv_s = 1.0 / scales.abs().clamp_min(1e-9)
    u = l * inv_s
    w = torch.einsum("mij,mj->mi", Rc, u * inv_s)            # A mu
    q = (u * u).sum(-1).clamp_min(1e-30)                     # mu^T A mu
    z2 = p[:, 2] * p[:, 2]
    sx = -z2 * w[:, 0] / q / fx
    sy = -z2 * w[:, 1] / q / fy
    a, b, c = cov2d.unbind(-1)
    reach = torch.sqrt((a * sx * sx + 2 * b * sx * sy + c * sy * sy).clamp_min(1e-30))
    cap = scales.abs().amax(1)
    f = torch.where(reach > cap, cap / reach, torch.ones_like(reach))
    return torch.stack([sx * f, sy * f], -1)


def project_gaussians(means: torch.Tensor, quats_wxyz: torch.Tensor, scales: torch.Tensor, camera,
                      T_world_cam: torch.Tensor, pose_delta: Optional[torch.Tensor] = None,
                      near: float = 0.01, far: float = 1e10, eps2d: float = EPS2D,
                      opacities: Optional[torch.Tensor] = None, force_ids: Optional[torch.Tensor] = None,
                      depth_mode: str = "surface") -> Projected:
    """EWA splatting: means (N, 3), quats_wxyz (N, 4), scales (N, 3) linear, camera: Camera, T_world_cam (4, 4),
    opacities (N,) optional.

    The screen radius is where the Gaussian's alpha falls below 1/255: ``sqrt(2 ln(255 o) lambda_max)`` of the
    dilated 2D covariance (3 sigma without opacities), so cutting the footprint at its box changes no pixel.
    Culls Gaussians behind ``near`` / beyond ``far``, below alpha 1/255, with a degenerate 2D covariance, or whose
    box misses the image. The perspective Jacobian is evaluated with x/z, y/z clamped to the image edges plus 30%
    of the half field of view (as gsplat), so Gaussians far outside the view do not blow up.
    ``force_ids`` (M,) skips culling and projects exactly those rows (to freeze the visible set).
    ``depth_mode`` "surface" adds :func:`depth_slopes` (per-pixel ray-Gaussian depth); "centre" renders every
    pixel of a Gaussian at its centre's depth (classic 3DGS, as gsplat).
    """
    dt = means.dtype
    R_cw, t_cw, centre = world_to_cam(T_world_cam.to(dt), pose_delta)
    with torch.no_grad():  # cheap pre-cull: depth range, and centre within the image grown by a bound on the radius
        pd = means.detach() @ R_cw.detach().T + t_cw.detach()
        zd = pd[:, 2]
        keep = (zd > near) & (zd < far)
        if opacities is not None:
            keep &= opacities.detach() >= ALPHA_MIN
        zs = zd.clamp_min(near)
        rb = 3.5 * scales.detach().abs().amax(1) * max(camera.fx, camera.fy) / zs + 3.5 * math.sqrt(eps2d) + 2
        ud = camera.fx * pd[:, 0] / zs + camera.cx
        vd = camera.fy * pd[:, 1] / zs + camera.cy
        keep &= (ud + rb > -0.5) & (ud - rb < camera.width - 0.5) & (vd + rb > -0.5) & (vd - rb < camera.height - 0.5)
    idx = torch.nonzero(keep).squeeze(1) if force_ids is None else force_ids
    p = means[idx] @ R_cw.T + t_cw                                     # (M, 3)
    z = p[:, 2]
    # Sigma_cam = W R S (W R S)^T; then J Sigma_cam J^T. Written as one GEMM plus elementwise terms: batched
    # (M, 3, 3) matmuls are slow on CPU.
    Rg = se3_torch.quat_wxyz_to_rot(quats_wxyz[idx])                             # (M, 3, 3)
    Ms = Rg * scales[idx][:, None, :]                                  # R S, (M, 3, 3)
    m = Ms.shape[0]
    Mc = (Ms.transpose(1, 2).reshape(-1, 3) @ R_cw.T).reshape(m, 3, 3).transpose(1, 2)   # W R S, (M, 3, 3)
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    # gsplat's limits: the image edges plus 30% of the half field of view, on each side (any principal point)
    mx = 0.3 * 0.5 * camera.width / fx
    my = 0.3 * 0.5 * camera.height / fy
    zinv = 1.0 / z
    tx = (p[:, 0] * zinv).clamp(-(cx + 0.5) / fx - mx, (camera.width - 0.5 - cx) / fx + mx)
    ty = (p[:, 1] * zinv).clamp(-(cy + 0.5) / fy - my, (camera.height - 0.5 - cy) / fy + my)
    # rows of J (W R S): J = [[fx/z, 0, -fx tx/z], [0, fy/z, -fy ty/z]]
    r0 = (fx * zinv)[:, None] * (Mc[:, 0, :] - tx[:, None] * Mc[:, 2, :])                 # (M, 3)
    r1 = (fy * zinv)[:, None] * (Mc[:, 1, :] - ty[:, None] * Mc[:, 2, :])
    a = (r0 * r0).sum(-1) + eps2d
    b = (r0 * r1).sum(-1)
    c = (r1 * r1).sum(-1) + eps2d
    det = a * c - b * b
    u = fx * p[:, 0] * zinv + cx
    v = fy * p[:, 1] * zinv + cy
    with torch.no_grad():
        mid = 0.5 * (a + c)
        lam = mid + torch.sqrt((mid * mid - det).clamp_min(0.1))
        if opacities is None:
            k2 = torch.full_like(lam, 9.0)
        else:
            k2 = 2.0 * torch.log((255.0 * opacities.detach()[idx]).clamp_min(1.0))
        rad = torch.ceil(torch.sqrt(k2 * lam))
        ok = ((det > 0) & (u + rad > -0.5) & (u - rad < camera.width - 0.5)
              & (v + rad > -0.5) & (v - rad < camera.height - 0.5) & torch.isfinite(u) & torch.isfinite(v))
        if force_ids is not None:
            ok = torch.ones_like(ok)
    sel = torch.nonzero(ok).squeeze(1)
    det_s = det[sel]
    conics = torch.stack([c[sel] / det_s, -b[sel] / det_s, a[sel] / det_s], -1)
    means2d = torch.stack([u[sel], v[sel]], -1)
    ids = idx[sel]
    dirs = means[ids] - centre
    dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    slopes = None
    if depth_mode == "surface":
        Rc = (Rg[sel].transpose(1, 2).reshape(-1, 3) @ R_cw.T).reshape(-1, 3, 3).transpose(1, 2)   # R_cw R
        slopes = depth_slopes(p[sel], Rc, scales[ids], fx, fy, torch.stack([a[sel], b[sel], c[sel]], -1))
    return Projected(ids, means2d, conics, z[sel], rad[sel].to(torch.int32).cpu().numpy(), dirs, slopes)


def tile_grid(width: int, height: int, tile: int = TILE) -> tuple[int, int]:
    return (width + tile - 1) // tile, (height + tile - 1) // tile


def tile_rects(means2d: np.ndarray, radii: np.ndarray, width: int, height: int, tile: int = TILE) -> np.ndarray:
    """(M, 2) centres and (M,) radii -> (M, 4) int32 tile ranges [x0, x1) x [y0, y1) the radius box touches."""
    ntx, nty = tile_grid(width, height, tile)
    u, v = means2d[:, 0].astype(np.float64), means2d[:, 1].astype(np.float64)
    r = radii.astype(np.float64)
    # pixels ix with |ix - u| <= r, ix in [0, W): tiles ix // tile
    x0 = np.clip(np.ceil(u - r), 0, width - 1) // tile
    x1 = np.clip(np.floor(u + r), 0, width - 1) // tile + 1
    y0 = np.clip(np.ceil(v - r), 0, height - 1) // tile
    y1 = np.clip(np.floor(v + r), 0, height - 1) // tile + 1
    rect = np.stack([x0, x1, y0, y1], 1).astype(np.int32)
    bad = (np.ceil(u - r) > width - 1) | (np.floor(u + r) < 0) | (np.ceil(v - r) > height - 1) | (np.floor(v + r) < 0)
    rect[bad] = 0
    np.clip(rect[:, 0:2], 0, ntx, out=rect[:, 0:2])
    np.clip(rect[:, 2:4], 0, nty, out=rect[:, 2:4])
    return rect


def bin_tiles_numpy(rects: np.ndarray, depths: np.ndarray, ntx: int, nty: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-tile Gaussian lists sorted front to back (vectorised numpy).

    rects (M, 4) from :func:`tile_rects`, depths (M,) -> (offsets (ntiles + 1,) int64, flat ids (n_isect,) int32):
    tile t holds ``flat[offsets[t]:offsets[t + 1]]``, nearest first (ties in input order).
    """
    m = rects.shape[0]
    ntiles = ntx * nty
    w = (rects[:, 1] - rects[:, 0]).astype(np.int64)
    h = (rects[:, 3] - rects[:, 2]).astype(np.int64)
    n = np.clip(w, 0, None) * np.clip(h, 0, None)
    gid = np.repeat(np.arange(m, dtype=np.int64), n)
    start = np.repeat(np.cumsum(n) - n, n)
    k = np.arange(gid.size, dtype=np.int64) - start
    wg = np.maximum(w[gid], 1)
    tile = (rects[gid, 2] + k // wg) * ntx + rects[gid, 0] + k % wg
    rank = np.empty(m, np.int64)
    rank[np.argsort(depths, kind="stable")] = np.arange(m)
    o = np.argsort(tile * max(m, 1) + rank[gid], kind="stable")
    counts = np.bincount(tile, minlength=ntiles)
    offsets = np.zeros(ntiles + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    return offsets, gid[o].astype(np.int32)

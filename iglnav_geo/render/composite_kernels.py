"""Fast CPU compositor: numba kernels, parallel over screen tiles (``prange``), with a hand-written backward.

Same maths as :func:`iglnav_geo.render.reference.composite_torch` (the tests hold this path to it). Forward keeps
per pixel the final transmittance and the end of its contributing list; backward walks each list back to front,
recovering the transmittance by division (as gsplat), and writes gradients per tile-Gaussian intersection
(race-free), summed per Gaussian afterwards. Kernels are compiled on first use and cached on disk (``cache=True``).
The projection that feeds it is :mod:`iglnav_geo.render.project_kernels`.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit, prange

from iglnav_geo.render.project import ALPHA_MAX, ALPHA_MIN, T_MIN, TILE, tile_grid
from iglnav_geo.render.project_kernels import prefer_openmp


@njit(cache=True)
def bin_tiles(rects, depths, ntx, nty):
    """Same result as :func:`iglnav_geo.render.project.bin_tiles_numpy` (depth-sorted per-tile lists)."""
    m = rects.shape[0]
    ntiles = ntx * nty
    order = np.argsort(depths, kind="mergesort")
    offsets = np.zeros(ntiles + 1, np.int64)
    for g in range(m):
        for ty in range(rects[g, 2], rects[g, 3]):
            for tx in range(rects[g, 0], rects[g, 1]):
                offsets[ty * ntx + tx + 1] += 1
    for t in range(ntiles):
        offsets[t + 1] += offsets[t]
    fill = offsets[:-1].copy()
    flat = np.empty(offsets[ntiles], np.int32)
    for i in range(m):
        g = order[i]
        for ty in range(rects[g, 2], rects[g, 3]):
            for tx in range(rects[g, 0], rects[g, 1]):
                t = ty * ntx + tx
                flat[fill[t]] = g
                fill[t] += 1
    return offsets, flat


# Columns of the per-Gaussian parameter table ``params`` (M, N_PARAMS) float32 the kernels read, and of the
# per-intersection gradient table they write (same layout; the RADIUS and SIGMA_LIMIT gradients stay zero).
(MEAN_U, MEAN_V, CONIC_A, CONIC_B, CONIC_C, OPACITY, RED, GREEN, BLUE, DEPTH, RADIUS, SIGMA_LIMIT,
 DEPTH_SLOPE_U, DEPTH_SLOPE_V) = range(14)
N_PARAMS = 14
# CONIC_A..C: the inverse screen covariance [[a, b], [b, c]]; RADIUS: screen radius (alpha < 1/255 beyond it);
# SIGMA_LIMIT: the Mahalanobis exponent above which alpha < 1/255; DEPTH_SLOPE_U/V: the screen slopes of the
# Gaussian's surface depth (zero: its centre depth at every pixel).


@njit(cache=True, fastmath=True, inline="always")
def _footprint(gp, tx0, ty0, tw, th):
    """A Gaussian's centre ``(u, v)`` and the pixels ``[xa, xb] x [ya, yb]`` of its radius box inside the tile."""
    u, v, r = gp[MEAN_U], gp[MEAN_V], gp[RADIUS]
    return (u, v, max(tx0, int(math.ceil(u - r))), min(tx0 + tw - 1, int(math.floor(u + r))),
            max(ty0, int(math.ceil(v - r))), min(ty0 + th - 1, int(math.floor(v + r))))


@njit(parallel=True, cache=True, fastmath=True)
def _forward(params, offsets, flat, width, height, ntx, tile, out_c, out_d, out_t, out_last):
    """Gaussian-major per tile: each Gaussian of the depth-sorted list visits only the tile pixels inside its
    radius box (beyond it alpha < 1/255 by construction of the radius), pixels that are done are skipped, and the
    tile stops when all its pixels are done. Outputs (H, W, 3) colour sum, (H, W) depth sum, (H, W) final
    transmittance, (H, W) int32 end of each pixel's contributing list (index into the tile list)."""
    ntiles = offsets.shape[0] - 1
    for t in prange(ntiles):
        s = offsets[t]
        n = offsets[t + 1] - s
        tx0 = (t % ntx) * tile
        ty0 = (t // ntx) * tile
        tw = min(tile, width - tx0)
        th = min(tile, height - ty0)
        npix = tw * th
        T = np.ones(tile * tile, np.float32)
        acc = np.zeros((tile * tile, 4), np.float32)
        last = np.zeros(tile * tile, np.int32)
        done = np.zeros(tile * tile, np.bool_)
        ndone = 0
        for k in range(n):
            gp = params[flat[s + k]]
            u, v, xa, xb, ya, yb = _footprint(gp, tx0, ty0, tw, th)
            ca, cb, cc, op, lim = gp[CONIC_A], gp[CONIC_B], gp[CONIC_C], gp[OPACITY], gp[SIGMA_LIMIT]
            zc, dzu, dzv = gp[DEPTH], gp[DEPTH_SLOPE_U], gp[DEPTH_SLOPE_V]
            for py in range(ya, yb + 1):
                dy = v - py
                for px in range(xa, xb + 1):
                    li = (py - ty0) * tile + (px - tx0)
                    if done[li]:
                        continue
                    dx = u - px
                    sig = 0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
                    if sig < 0.0 or sig > lim:
                        continue
                    al = min(ALPHA_MAX, op * math.exp(-sig))
                    if al < ALPHA_MIN:
                        continue
                    nT = T[li] * (1.0 - al)
                    if nT <= T_MIN:
                        done[li] = True
                        ndone += 1
                        continue
                    w = al * T[li]
                    acc[li, 0] += w * gp[RED]
                    acc[li, 1] += w * gp[GREEN]
                    acc[li, 2] += w * gp[BLUE]
                    acc[li, 3] += w * (zc - dzu * dx - dzv * dy)
                    T[li] = nT
                    last[li] = k + 1
            if ndone == npix:
                break
        for py in range(ty0, ty0 + th):
            for px in range(tx0, tx0 + tw):
                li = (py - ty0) * tile + (px - tx0)
                out_c[py, px, 0] = acc[li, 0]
                out_c[py, px, 1] = acc[li, 1]
                out_c[py, px, 2] = acc[li, 2]
                out_d[py, px] = acc[li, 3]
                out_t[py, px] = T[li]
                out_last[py, px] = last[li]


@njit(parallel=True, cache=True, fastmath=True)
def _backward(params, offsets, flat, width, height, ntx, tile, T_final, last_idx, grad_colour, grad_depth,
              grad_alpha, g_isect):
    """Gradients per intersection ``g_isect`` (n_isect, N_PARAMS) w.r.t. the ``params`` columns, from the image
    gradients ``grad_colour`` (H, W, 3), ``grad_depth`` (H, W) (of the depth sum) and ``grad_alpha`` (H, W).
    Back to front over the tile list, per-pixel state recovered by division."""
    ntiles = offsets.shape[0] - 1
    for t in prange(ntiles):
        s = offsets[t]
        tx0 = (t % ntx) * tile
        ty0 = (t // ntx) * tile
        tw = min(tile, width - tx0)
        th = min(tile, height - ty0)
        T = np.empty(tile * tile, np.float32)
        TN = np.empty(tile * tile, np.float32)
        last = np.zeros(tile * tile, np.int32)
        gpx = np.zeros((tile * tile, 5), np.float32)     # dL/d colour sum (3), depth sum, alpha
        rec = np.zeros((tile * tile, 4), np.float32)     # colour and depth of what lies behind, normalised
        kmax = 0
        for py in range(ty0, ty0 + th):
            for px in range(tx0, tx0 + tw):
                li = (py - ty0) * tile + (px - tx0)
                T[li] = T_final[py, px]
                TN[li] = T_final[py, px]
                last[li] = last_idx[py, px]
                kmax = max(kmax, last[li])
                gpx[li, 0] = grad_colour[py, px, 0]
                gpx[li, 1] = grad_colour[py, px, 1]
                gpx[li, 2] = grad_colour[py, px, 2]
                gpx[li, 3] = grad_depth[py, px]
                gpx[li, 4] = grad_alpha[py, px]
        for k in range(kmax - 1, -1, -1):
            gp = params[flat[s + k]]
            u, v, xa, xb, ya, yb = _footprint(gp, tx0, ty0, tw, th)
            ca, cb, cc, op, lim = gp[CONIC_A], gp[CONIC_B], gp[CONIC_C], gp[OPACITY], gp[SIGMA_LIMIT]
            zc, dzu, dzv = gp[DEPTH], gp[DEPTH_SLOPE_U], gp[DEPTH_SLOPE_V]
            g_slope_u = 0.0
            g_slope_v = 0.0
            g_mean_u = 0.0
            g_mean_v = 0.0
            g_conic_a = 0.0
            g_conic_b = 0.0
            g_conic_c = 0.0
            g_opacity = 0.0
            g_red = 0.0
            g_green = 0.0
            g_blue = 0.0
            g_depth = 0.0
            for py in range(ya, yb + 1):
                dy = v - py
                for px in range(xa, xb + 1):
                    li = (py - ty0) * tile + (px - tx0)
                    if k >= last[li]:
                        continue
                    dx = u - px
                    sig = 0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
                    if sig < 0.0 or sig > lim:
                        continue
                    G = math.exp(-sig)
                    a0 = op * G
                    al = min(ALPHA_MAX, a0)
                    if al < ALPHA_MIN:
                        continue
                    om = 1.0 - al
                    Tk = T[li] / om
                    T[li] = Tk
                    w = al * Tk
                    g_red += w * gpx[li, 0]
                    g_green += w * gpx[li, 1]
                    g_blue += w * gpx[li, 2]
                    zp = zc - dzu * dx - dzv * dy
                    gzp = w * gpx[li, 3]
                    g_depth += gzp
                    g_slope_u -= dx * gzp
                    g_slope_v -= dy * gzp
                    g_mean_u -= dzu * gzp
                    g_mean_v -= dzv * gzp
                    dal = (Tk * ((gp[RED] - rec[li, 0]) * gpx[li, 0] + (gp[GREEN] - rec[li, 1]) * gpx[li, 1]
                                 + (gp[BLUE] - rec[li, 2]) * gpx[li, 2] + (zp - rec[li, 3]) * gpx[li, 3])
                           + TN[li] / om * gpx[li, 4])
                    rec[li, 0] = al * gp[RED] + om * rec[li, 0]
                    rec[li, 1] = al * gp[GREEN] + om * rec[li, 1]
                    rec[li, 2] = al * gp[BLUE] + om * rec[li, 2]
                    rec[li, 3] = al * zp + om * rec[li, 3]
                    if a0 <= ALPHA_MAX:
                        g_opacity += G * dal
                        dsig = -a0 * dal
                        g_mean_u += dsig * (ca * dx + cb * dy)
                        g_mean_v += dsig * (cb * dx + cc * dy)
                        g_conic_a += 0.5 * dx * dx * dsig
                        g_conic_b += dx * dy * dsig
                        g_conic_c += 0.5 * dy * dy * dsig
            o = s + k
            g_isect[o, MEAN_U] = g_mean_u
            g_isect[o, MEAN_V] = g_mean_v
            g_isect[o, CONIC_A] = g_conic_a
            g_isect[o, CONIC_B] = g_conic_b
            g_isect[o, CONIC_C] = g_conic_c
            g_isect[o, OPACITY] = g_opacity
            g_isect[o, RED] = g_red
            g_isect[o, GREEN] = g_green
            g_isect[o, BLUE] = g_blue
            g_isect[o, DEPTH] = g_depth
            g_isect[o, DEPTH_SLOPE_U] = g_slope_u
            g_isect[o, DEPTH_SLOPE_V] = g_slope_v


@njit(cache=True)
def _reduce(flat, g_isect, m):
    out = np.zeros((m, N_PARAMS), np.float32)
    for k in range(flat.shape[0]):
        g = flat[k]
        for j in range(N_PARAMS):
            out[g, j] += g_isect[k, j]
    return out


class _Composite(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, colors, opacities, depths, radii, offsets, flat, width, height, slopes):
        params = np.zeros((means2d.shape[0], N_PARAMS), np.float32)
        params[:, MEAN_U:MEAN_V + 1] = means2d.detach().cpu().numpy()
        params[:, CONIC_A:CONIC_C + 1] = conics.detach().cpu().numpy()
        op = opacities.detach().cpu().numpy()
        params[:, OPACITY] = op
        params[:, RED:BLUE + 1] = colors.detach().cpu().numpy()
        params[:, DEPTH] = depths.detach().cpu().numpy()
        params[:, RADIUS] = radii
        if slopes is not None:
            params[:, DEPTH_SLOPE_U:DEPTH_SLOPE_V + 1] = slopes.detach().cpu().numpy()
        # sigma above ln(255 o) means alpha < 1/255: skip without exp (a hair of slack for rounding)
        params[:, SIGMA_LIMIT] = np.log(np.maximum(255.0 * op, 1e-30)) + 1e-3
        ntx, _ = tile_grid(width, height, TILE)
        out_c = np.zeros((height, width, 3), np.float32)
        out_d = np.zeros((height, width), np.float32)
        out_t = np.ones((height, width), np.float32)
        out_last = np.zeros((height, width), np.int32)
        if flat.size:
            prefer_openmp()
            _forward(params, offsets, flat, width, height, ntx, TILE, out_c, out_d, out_t, out_last)
        ctx.state = (params, offsets, flat, width, height, out_t, out_last)
        ctx.has_slopes = slopes is not None
        dt, dev = means2d.dtype, means2d.device
        alpha = 1.0 - out_t
        return (torch.from_numpy(out_c).to(dt).to(dev), torch.from_numpy(out_d).to(dt).to(dev),
                torch.from_numpy(alpha).to(dt).to(dev))

    @staticmethod
    def backward(ctx, g_colour, g_depth, g_alpha):
        params, offsets, flat, width, height, out_t, out_last = ctx.state
        m = params.shape[0]
        ntx, _ = tile_grid(width, height, TILE)

        def arr(g, shape):
            if g is None:
                return np.zeros(shape, np.float32)
            return np.ascontiguousarray(g.detach().cpu().numpy(), dtype=np.float32)

        gc = arr(g_colour, (height, width, 3))
        gd = arr(g_depth, (height, width))
        ga = arr(g_alpha, (height, width))
        g_isect = np.zeros((flat.size, N_PARAMS), np.float32)
        if flat.size:
            _backward(params, offsets, flat, width, height, ntx, TILE, out_t, out_last, gc, gd, ga, g_isect)
            g = _reduce(flat, g_isect, m)
        else:
            g = np.zeros((m, N_PARAMS), np.float32)
        ref = g_colour if g_colour is not None else (g_depth if g_depth is not None else g_alpha)
        g = torch.from_numpy(g).to(dtype=ref.dtype, device=ref.device)
        return (g[:, MEAN_U:MEAN_V + 1], g[:, CONIC_A:CONIC_C + 1], g[:, RED:BLUE + 1], g[:, OPACITY], g[:, DEPTH],
                None, None, None, None, None, g[:, DEPTH_SLOPE_U:DEPTH_SLOPE_V + 1] if ctx.has_slopes else None)


def composite_numba(means2d, conics, colors, opacities, depths, radii, offsets, flat, width, height,
                    depth_slopes=None):
    """Same contract as :func:`iglnav_geo.render.reference.composite_torch`, differentiable; ``radii`` (M,) are
    the opacity-aware screen radii of :func:`iglnav_geo.render.project.project_gaussians`."""
    return _Composite.apply(means2d, conics, colors, opacities, depths, radii, offsets, flat, width, height,
                            depth_slopes)

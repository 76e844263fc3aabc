"""Fast CPU compositor: numba kernels, parallel over screen tiles (``prange``), with a hand-written backward.

Same maths as :mod:`iglnav_geo.render.reference` (the tests hold this path to it). Forward keeps per pixel the final
transmittance and the end of its contributing list; backward walks each list back to front, recovering the
transmittance by division (as gsplat), and writes gradients per tile-Gaussian intersection (race-free), summed per
Gaussian afterwards. Kernels are compiled on first use and cached on disk (``cache=True``).
"""
from __future__ import annotations

import math

import numba
import numpy as np
import torch
from numba import njit, prange

# The TBB beside open3d is older than numba accepts (a NumbaWarning at the first parallel call): prefer OpenMP.
numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

from iglnav_geo.render.project import ALPHA_MAX, ALPHA_MIN, T_MIN, TILE, tile_grid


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


# params columns (M, NP) float32
U, V, CA, CB, CC, OP, CR, CG, CBL, Z, RAD, LIM, DZU, DZV = range(14)
NP = 14   # DZU, DZV: screen slopes of the Gaussian's surface depth (zero: its centre depth at every pixel)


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
            u = gp[U]
            v = gp[V]
            r = gp[RAD]
            xa = max(tx0, int(math.ceil(u - r)))
            xb = min(tx0 + tw - 1, int(math.floor(u + r)))
            ya = max(ty0, int(math.ceil(v - r)))
            yb = min(ty0 + th - 1, int(math.floor(v + r)))
            ca = gp[CA]
            cb = gp[CB]
            cc = gp[CC]
            op = gp[OP]
            lim = gp[LIM]
            zc = gp[Z]
            dzu = gp[DZU]
            dzv = gp[DZV]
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
                    acc[li, 0] += w * gp[CR]
                    acc[li, 1] += w * gp[CG]
                    acc[li, 2] += w * gp[CBL]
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
def _backward(params, offsets, flat, width, height, ntx, tile, T_final, last_idx, g_c, g_d, g_a, g_isect):
    """Gradients per intersection g_isect (n_isect, NP) w.r.t. params (u v a b c opacity r g b z, depth slopes;
    radius and limit columns unused). Back to front over the tile list, per-pixel state recovered by division."""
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
                gpx[li, 0] = g_c[py, px, 0]
                gpx[li, 1] = g_c[py, px, 1]
                gpx[li, 2] = g_c[py, px, 2]
                gpx[li, 3] = g_d[py, px]
                gpx[li, 4] = g_a[py, px]
        for k in range(kmax - 1, -1, -1):
            gp = params[flat[s + k]]
            u = gp[U]
            v = gp[V]
            r = gp[RAD]
            xa = max(tx0, int(math.ceil(u - r)))
            xb = min(tx0 + tw - 1, int(math.floor(u + r)))
            ya = max(ty0, int(math.ceil(v - r)))
            yb = min(ty0 + th - 1, int(math.floor(v + r)))
            ca = gp[CA]
            cb = gp[CB]
            cc = gp[CC]
            op = gp[OP]
            lim = gp[LIM]
            zc = gp[Z]
            dzu = gp[DZU]
            dzv = gp[DZV]
            g_dzu = 0.0
            g_dzv = 0.0
            g_u = 0.0
            g_v = 0.0
            g_a_ = 0.0
            g_b_ = 0.0
            g_c_ = 0.0
            g_o = 0.0
            g_r = 0.0
            g_g = 0.0
            g_bl = 0.0
            g_z = 0.0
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
                    g_r += w * gpx[li, 0]
                    g_g += w * gpx[li, 1]
                    g_bl += w * gpx[li, 2]
                    zp = zc - dzu * dx - dzv * dy
                    gzp = w * gpx[li, 3]
                    g_z += gzp
                    g_dzu -= dx * gzp
                    g_dzv -= dy * gzp
                    g_u -= dzu * gzp
                    g_v -= dzv * gzp
                    dal = (Tk * ((gp[CR] - rec[li, 0]) * gpx[li, 0] + (gp[CG] - rec[li, 1]) * gpx[li, 1]
                                 + (gp[CBL] - rec[li, 2]) * gpx[li, 2] + (zp - rec[li, 3]) * gpx[li, 3])
                           + TN[li] / om * gpx[li, 4])
                    rec[li, 0] = al * gp[CR] + om * rec[li, 0]
                    rec[li, 1] = al * gp[CG] + om * rec[li, 1]
                    rec[li, 2] = al * gp[CBL] + om * rec[li, 2]
                    rec[li, 3] = al * zp + om * rec[li, 3]
                    if a0 <= ALPHA_MAX:
                        g_o += G * dal
                        dsig = -a0 * dal
                        g_u += dsig * (ca * dx + cb * dy)
                        g_v += dsig * (cb * dx + cc * dy)
                        g_a_ += 0.5 * dx * dx * dsig
                        g_b_ += dx * dy * dsig
                        g_c_ += 0.5 * dy * dy * dsig
            o = s + k
            g_isect[o, U] = g_u
            g_isect[o, V] = g_v
            g_isect[o, CA] = g_a_
            g_isect[o, CB] = g_b_
            g_isect[o, CC] = g_c_
            g_isect[o, OP] = g_o
            g_isect[o, CR] = g_r
            g_isect[o, CG] = g_g
            g_isect[o, CBL] = g_bl
            g_isect[o, Z] = g_z
            g_isect[o, DZU] = g_dzu
            g_isect[o, DZV] = g_dzv


@njit(cache=True)
def _reduce(flat, g_isect, m):
    out = np.zeros((m, NP), np.float32)
    for k in range(flat.shape[0]):
        g = flat[k]
        for j in range(NP):
            out[g, j] += g_isect[k, j]
    return out


class _Composite(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, colors, opacities, depths, radii, offsets, flat, width, height, slopes):
        params = np.zeros((means2d.shape[0], NP), np.float32)
        params[:, U:V + 1] = means2d.detach().cpu().numpy()
        params[:, CA:CC + 1] = conics.detach().cpu().numpy()
        op = opacities.detach().cpu().numpy()
        params[:, OP] = op
        params[:, CR:CBL + 1] = colors.detach().cpu().numpy()
        params[:, Z] = depths.detach().cpu().numpy()
        params[:, RAD] = radii
        if slopes is not None:
            params[:, DZU:DZV + 1] = slopes.detach().cpu().numpy()
        # sigma above ln(255 o) means alpha < 1/255: skip without exp (a hair of slack for rounding)
        params[:, LIM] = np.log(np.maximum(255.0 * op, 1e-30)) + 1e-3
        ntx, _ = tile_grid(width, height, TILE)
        out_c = np.zeros((height, width, 3), np.float32)
        out_d = np.zeros((height, width), np.float32)
        out_t = np.ones((height, width), np.float32)
        out_last = np.zeros((height, width), np.int32)
        if flat.size:
            _forward(params, offsets, flat, width, height, ntx, TILE, out_c, out_d, out_t, out_last)
        ctx.state = (params, offsets, flat, width, height, out_t, out_last)
        ctx.has_slopes = slopes is not None
        dt, dev = means2d.dtype, means2d.device
        alpha = 1.0 - out_t
        return (torch.from_numpy(out_c).to(dt).to(dev), torch.from_numpy(out_d).to(dt).to(dev),
                torch.from_numpy(alpha).to(dt).to(dev))

    @staticmethod
    def backward(ctx, g_c, g_d, g_a):
        params, offsets, flat, width, height, out_t, out_last = ctx.state
        m = params.shape[0]
        ntx, _ = tile_grid(width, height, TILE)

        def arr(g, shape):
            if g is None:
                return np.zeros(shape, np.float32)
            return np.ascontiguousarray(g.detach().cpu().numpy(), dtype=np.float32)

        gc = arr(g_c, (height, width, 3))
        gd = arr(g_d, (height, width))
        ga = arr(g_a, (height, width))
        g_isect = np.zeros((flat.size, NP), np.float32)
        if flat.size:
            _backward(params, offsets, flat, width, height, ntx, TILE, out_t, out_last, gc, gd, ga, g_isect)
            g = _reduce(flat, g_isect, m)
        else:
            g = np.zeros((m, NP), np.float32)
        ref = g_c if g_c is not None else (g_d if g_d is not None else g_a)
        g = torch.from_numpy(g).to(dtype=ref.dtype, device=ref.device)
        return (g[:, U:V + 1], g[:, CA:CC + 1], g[:, CR:CBL + 1], g[:, OP], g[:, Z], None, None, None, None,
                None, g[:, DZU:DZV + 1] if ctx.has_slopes else None)


def composite_numba(means2d, conics, colors, opacities, depths, radii, offsets, flat, width, height,
                    depth_slopes=None):
    """Same contract as :func:`iglnav_geo.render.reference.composite_torch`, differentiable; ``radii`` (M,) are
    the opacity-aware screen radii of :func:`iglnav_geo.render.project.project_gaussians`."""
    return _Composite.apply(means2d, conics, colors, opacities, depths, radii, offsets, flat, width, height,
                            depth_slopes)


# ---------------------------------------------------------------------------------------------------- projection
@njit(cache=True, fastmath=True, inline="always")
def _rc_col(Rcw, R, j):
    """Column j of Rc = Rcw R: the Gaussian's j-th axis in the camera frame."""
    return (Rcw[0, 0] * R[0, j] + Rcw[0, 1] * R[1, j] + Rcw[0, 2] * R[2, j],
            Rcw[1, 0] * R[0, j] + Rcw[1, 1] * R[1, j] + Rcw[1, 2] * R[2, j],
            Rcw[2, 0] * R[0, j] + Rcw[2, 1] * R[1, j] + Rcw[2, 2] * R[2, j])


@njit(cache=True, fastmath=True, inline="always")
def _surface_slope(Rcw, R, s0, s1, s2, x, y, z, fx, fy):
    """Uncapped screen slopes of the surface depth (:func:`iglnav_geo.render.project.depth_slopes`) of a Gaussian
    with axes Rcw R, scales (s0, s1, s2), centre p = (x, y, z) in the camera: l = Rc^T p, u = l / |s|,
    w = A p = Rc (u / |s|), q = |u|^2, slope = -z^2 (w_x / fx, w_y / fy) / q. Returns (sx, sy, w_x, w_y, q, max |s|).
    """
    w0, w1, q, smax = 0.0, 0.0, 0.0, 0.0
    for j in range(3):
        rc0, rc1, rc2 = _rc_col(Rcw, R, j)
        sa = abs(s0 if j == 0 else (s1 if j == 1 else s2))
        smax = max(smax, sa)
        inv = 1.0 / max(sa, 1e-9)
        uj = (rc0 * x + rc1 * y + rc2 * z) * inv
        q += uj * uj
        w0 += rc0 * uj * inv
        w1 += rc1 * uj * inv
    q = max(q, 1e-30)
    return -z * z * w0 / q / fx, -z * z * w1 / q / fy, w0, w1, q, smax


@njit(cache=True, fastmath=True, inline="always")
def _slope_reach(sx, sy, a, b, c):
    """Depth change across one sigma of the screen covariance [[a, b], [b, c]] along the slope (capped at max |s|)."""
    return math.sqrt(max(a * sx * sx + 2 * b * sx * sy + c * sy * sy, 1e-30))


@njit(parallel=True, cache=True, fastmath=True)
def _project_fwd(means, quats, scales, opac, Rcw, tcw, cam, near, far, eps2d, surface, out, valid):
    """Per Gaussian (the maths of :func:`iglnav_geo.render.project.project_gaussians`): out (N, 9) =
    u v conic_a conic_b conic_c z radius dz/du dz/dv; valid (N,) bool. cam = (fx fy cx cy W H).
    ``surface``: the screen slopes of the surface depth (:func:`iglnav_geo.render.project.depth_slopes`), else 0."""
    fx, fy, cx, cy, W, H = cam[0], cam[1], cam[2], cam[3], cam[4], cam[5]
    mx = 0.3 * 0.5 * W / fx
    my = 0.3 * 0.5 * H / fy
    lox, hix = -(cx + 0.5) / fx - mx, (W - 0.5 - cx) / fx + mx
    loy, hiy = -(cy + 0.5) / fy - my, (H - 0.5 - cy) / fy + my
    for i in prange(means.shape[0]):
        valid[i] = False
        m0, m1, m2 = means[i, 0], means[i, 1], means[i, 2]
        x = Rcw[0, 0] * m0 + Rcw[0, 1] * m1 + Rcw[0, 2] * m2 + tcw[0]
        y = Rcw[1, 0] * m0 + Rcw[1, 1] * m1 + Rcw[1, 2] * m2 + tcw[1]
        z = Rcw[2, 0] * m0 + Rcw[2, 1] * m1 + Rcw[2, 2] * m2 + tcw[2]
        o = opac[i]
        if not (z > near and z < far and o >= ALPHA_MIN):
            continue
        qw, qx, qy, qz = quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3]
        qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qn = max(qn, 1e-12)
        qw, qx, qy, qz = qw / qn, qx / qn, qy / qn, qz / qn
        R = np.empty((3, 3))
        R[0, 0] = 1 - 2 * (qy * qy + qz * qz)
        R[0, 1] = 2 * (qx * qy - qw * qz)
        R[0, 2] = 2 * (qx * qz + qw * qy)
        R[1, 0] = 2 * (qx * qy + qw * qz)
        R[1, 1] = 1 - 2 * (qx * qx + qz * qz)
        R[1, 2] = 2 * (qy * qz - qw * qx)
        R[2, 0] = 2 * (qx * qz - qw * qy)
        R[2, 1] = 2 * (qy * qz + qw * qx)
        R[2, 2] = 1 - 2 * (qx * qx + qy * qy)
        zinv = 1.0 / z
        tx = min(max(x * zinv, lox), hix)
        ty = min(max(y * zinv, loy), hiy)
        a = eps2d
        b = 0.0
        c = eps2d
        for j in range(3):  # columns of Mc = Rcw R S
            sj = scales[i, j]
            mc0 = (Rcw[0, 0] * R[0, j] + Rcw[0, 1] * R[1, j] + Rcw[0, 2] * R[2, j]) * sj
            mc1 = (Rcw[1, 0] * R[0, j] + Rcw[1, 1] * R[1, j] + Rcw[1, 2] * R[2, j]) * sj
            mc2 = (Rcw[2, 0] * R[0, j] + Rcw[2, 1] * R[1, j] + Rcw[2, 2] * R[2, j]) * sj
            r0 = fx * zinv * (mc0 - tx * mc2)
            r1 = fy * zinv * (mc1 - ty * mc2)
            a += r0 * r0
            b += r0 * r1
            c += r1 * r1
        det = a * c - b * b
        if not det > 0:
            continue
        u = fx * x * zinv + cx
        v = fy * y * zinv + cy
        mid = 0.5 * (a + c)
        lam = mid + math.sqrt(max(mid * mid - det, 0.1))
        k2 = 2.0 * math.log(max(255.0 * o, 1.0))
        rad = math.ceil(math.sqrt(k2 * lam))
        if not (u + rad > -0.5 and u - rad < W - 0.5 and v + rad > -0.5 and v - rad < H - 0.5):
            continue
        out[i, 0] = u
        out[i, 1] = v
        out[i, 2] = c / det
        out[i, 3] = -b / det
        out[i, 4] = a / det
        out[i, 5] = z
        out[i, 6] = rad
        out[i, 7] = 0.0
        out[i, 8] = 0.0
        if surface:
            sx, sy, _, _, _, smax = _surface_slope(Rcw, R, scales[i, 0], scales[i, 1], scales[i, 2], x, y, z, fx, fy)
            reach = _slope_reach(sx, sy, a, b, c)
            f = smax / reach if reach > smax else 1.0
            out[i, 7] = sx * f
            out[i, 8] = sy * f
        valid[i] = True


@njit(parallel=True, cache=True, fastmath=True)
def _project_bwd(ids, means, quats, scales, Rcw, tcw, cam, eps2d, g2d, g_means, g_quats, g_scales, g_pose):
    """Backward of :func:`_project_fwd` for the visible ``ids``: g2d (M, 8) = dL/d(u v A B C z dz/du dz/dv) ->
    g_means (M, 3), g_quats (M, 4), g_scales (M, 3), g_pose (M, 12) = per-Gaussian dL/dRcw (9, row-major) and
    dL/dtcw (3) (summed by the caller)."""
    fx, fy, cx, cy, W, H = cam[0], cam[1], cam[2], cam[3], cam[4], cam[5]
    mx = 0.3 * 0.5 * W / fx
    my = 0.3 * 0.5 * H / fy
    lox, hix = -(cx + 0.5) / fx - mx, (W - 0.5 - cx) / fx + mx
    loy, hiy = -(cy + 0.5) / fy - my, (H - 0.5 - cy) / fy + my
    for n in prange(ids.shape[0]):
        i = ids[n]
        m = np.empty(3)
        for k in range(3):
            m[k] = means[i, k]
        p = np.empty(3)
        for r in range(3):
            p[r] = Rcw[r, 0] * m[0] + Rcw[r, 1] * m[1] + Rcw[r, 2] * m[2] + tcw[r]
        x, y, z = p[0], p[1], p[2]
        q0 = np.empty(4)
        for k in range(4):
            q0[k] = quats[i, k]
        qn = max(math.sqrt(q0[0] ** 2 + q0[1] ** 2 + q0[2] ** 2 + q0[3] ** 2), 1e-12)
        qw, qx, qy, qz = q0[0] / qn, q0[1] / qn, q0[2] / qn, q0[3] / qn
        R = np.empty((3, 3))
        R[0, 0] = 1 - 2 * (qy * qy + qz * qz)
        R[0, 1] = 2 * (qx * qy - qw * qz)
        R[0, 2] = 2 * (qx * qz + qw * qy)
        R[1, 0] = 2 * (qx * qy + qw * qz)
        R[1, 1] = 1 - 2 * (qx * qx + qz * qz)
        R[1, 2] = 2 * (qy * qz - qw * qx)
        R[2, 0] = 2 * (qx * qz - qw * qy)
        R[2, 1] = 2 * (qy * qz + qw * qx)
        R[2, 2] = 1 - 2 * (qx * qx + qy * qy)
        zinv = 1.0 / z
        rx, ry = x * zinv, y * zinv
        tx = min(max(rx, lox), hix)
        ty = min(max(ry, loy), hiy)
        M = np.empty((3, 3))      # R S
        Mc = np.empty((3, 3))     # Rcw R S
        for j in range(3):
            for r in range(3):
                M[r, j] = R[r, j] * scales[i, j]
        for r in range(3):
            for j in range(3):
                Mc[r, j] = Rcw[r, 0] * M[0, j] + Rcw[r, 1] * M[1, j] + Rcw[r, 2] * M[2, j]
        r0 = np.empty(3)
        r1 = np.empty(3)
        for j in range(3):
            r0[j] = fx * zinv * (Mc[0, j] - tx * Mc[2, j])
            r1[j] = fy * zinv * (Mc[1, j] - ty * Mc[2, j])
        a = eps2d + r0[0] * r0[0] + r0[1] * r0[1] + r0[2] * r0[2]
        b = r0[0] * r1[0] + r0[1] * r1[1] + r0[2] * r1[2]
        c = eps2d + r1[0] * r1[0] + r1[1] * r1[1] + r1[2] * r1[2]
        det = a * c - b * b
        gu, gv, gA, gB, gC, gz = g2d[n, 0], g2d[n, 1], g2d[n, 2], g2d[n, 3], g2d[n, 4], g2d[n, 5]
        d2 = det * det
        ga = (-gA * c * c + gB * b * c - gC * b * b) / d2
        gb = (2 * gA * b * c - gB * (det + 2 * b * b) + 2 * gC * a * b) / d2
        gc = (-gA * b * b + gB * a * b - gC * a * a) / d2
        # the surface-depth slopes (_surface_slope), then the cap: eff = smax sl / D where D = _slope_reach > smax
        gRc = np.zeros((3, 3))
        gsl = np.zeros(3)
        gp_sl = np.zeros(3)
        G0 = g2d[n, 6]
        G1 = g2d[n, 7]
        if G0 != 0.0 or G1 != 0.0:
            sx, sy, w0, w1, q, smax = _surface_slope(Rcw, R, scales[i, 0], scales[i, 1], scales[i, 2], x, y, z,
                                                     fx, fy)
            D = _slope_reach(sx, sy, a, b, c)
            if D > smax:
                sg = sx * G0 + sy * G1
                h0 = a * sx + b * sy     # (Sigma_2d sl)
                h1 = b * sx + c * sy
                D3 = D * D * D
                gD = -smax * sg / (D * D)
                ga += gD * sx * sx / (2 * D)
                gb += gD * sx * sy / D
                gc += gD * sy * sy / (2 * D)
                nt = 0
                for j in range(3):
                    if abs(scales[i, j]) == smax:
                        nt += 1
                for j in range(3):   # ties share the gradient of the max (as torch's amax)
                    if abs(scales[i, j]) == smax:
                        gsl[j] += sg / D / nt * (1.0 if scales[i, j] > 0 else -1.0)
                G0, G1 = smax * (G0 / D - h0 * sg / D3), smax * (G1 / D - h1 * sg / D3)
            z2 = z * z
            Gx = G0 / fx
            Gy = G1 / fy
            gw0 = -z2 / q * Gx
            gw1 = -z2 / q * Gy
            e = Gx * w0 + Gy * w1
            gq = z2 / (q * q) * e
            gp_sl[2] += -2.0 * z / q * e
            for j in range(3):
                rc0, rc1, rc2 = _rc_col(Rcw, R, j)
                inv = 1.0 / max(abs(scales[i, j]), 1e-9)
                lj = rc0 * x + rc1 * y + rc2 * z
                uj = lj * inv
                gwl = rc0 * gw0 + rc1 * gw1
                gRc[0, j] += gw0 * uj * inv
                gRc[1, j] += gw1 * uj * inv
                g_uj = 2.0 * uj * gq + gwl * inv
                g_inv = gwl * uj + g_uj * lj
                gl = g_uj * inv
                if abs(scales[i, j]) > 1e-9:
                    gsl[j] += -g_inv * inv * inv * (1.0 if scales[i, j] > 0 else -1.0)
                gp_sl[0] += rc0 * gl
                gp_sl[1] += rc1 * gl
                gp_sl[2] += rc2 * gl
                gRc[0, j] += x * gl
                gRc[1, j] += y * gl
                gRc[2, j] += z * gl
        g_zinv = 0.0
        g_tx = 0.0
        g_ty = 0.0
        gMc = np.empty((3, 3))
        for j in range(3):
            gr0 = 2 * ga * r0[j] + gb * r1[j]
            gr1 = gb * r0[j] + 2 * gc * r1[j]
            gMc[0, j] = fx * zinv * gr0
            gMc[1, j] = fy * zinv * gr1
            gMc[2, j] = -fx * zinv * tx * gr0 - fy * zinv * ty * gr1
            g_zinv += fx * (Mc[0, j] - tx * Mc[2, j]) * gr0 + fy * (Mc[1, j] - ty * Mc[2, j]) * gr1
            g_tx += -fx * zinv * Mc[2, j] * gr0
            g_ty += -fy * zinv * Mc[2, j] * gr1
        gx = fx * zinv * gu
        gy = fy * zinv * gv
        g_zinv += fx * x * gu + fy * y * gv
        if rx > lox and rx < hix:
            gx += g_tx * zinv
            g_zinv += g_tx * x
        if ry > loy and ry < hiy:
            gy += g_ty * zinv
            g_zinv += g_ty * y
        gzz = gz - g_zinv * zinv * zinv
        gp = np.empty(3)
        gp[0], gp[1], gp[2] = gx, gy, gzz
        for k in range(3):
            gp[k] += gp_sl[k]
        for k in range(3):
            g_means[n, k] = Rcw[0, k] * gp[0] + Rcw[1, k] * gp[1] + Rcw[2, k] * gp[2]
        for r in range(3):
            for k in range(3):
                # dL/dRcw from p = Rcw m + t and Mc = Rcw M
                g_pose[n, 3 * r + k] = (gp[r] * m[k] + gMc[r, 0] * M[k, 0] + gMc[r, 1] * M[k, 1]
                                        + gMc[r, 2] * M[k, 2]
                                        + gRc[r, 0] * R[k, 0] + gRc[r, 1] * R[k, 1] + gRc[r, 2] * R[k, 2])
            g_pose[n, 9 + r] = gp[r]
        G = np.empty((3, 3))   # dL/dR (Gaussian rotation), via gM = Rcw^T gMc
        for r in range(3):
            for j in range(3):
                gM = Rcw[0, r] * gMc[0, j] + Rcw[1, r] * gMc[1, j] + Rcw[2, r] * gMc[2, j]
                G[r, j] = gM * scales[i, j] + Rcw[0, r] * gRc[0, j] + Rcw[1, r] * gRc[1, j] + Rcw[2, r] * gRc[2, j]
                if r == 0:
                    g_scales[n, j] = gsl[j]
                g_scales[n, j] += gM * R[r, j]
        gw_ = 2 * (-qz * G[0, 1] + qy * G[0, 2] + qz * G[1, 0] - qx * G[1, 2] - qy * G[2, 0] + qx * G[2, 1])
        gx_ = 2 * (qy * G[0, 1] + qz * G[0, 2] + qy * G[1, 0] - 2 * qx * G[1, 1] - qw * G[1, 2] + qz * G[2, 0]
                   + qw * G[2, 1] - 2 * qx * G[2, 2])
        gy_ = 2 * (-2 * qy * G[0, 0] + qx * G[0, 1] + qw * G[0, 2] + qx * G[1, 0] + qz * G[1, 2] - qw * G[2, 0]
                   + qz * G[2, 1] - 2 * qy * G[2, 2])
        gz_ = 2 * (-2 * qz * G[0, 0] - qw * G[0, 1] + qx * G[0, 2] + qw * G[1, 0] - 2 * qz * G[1, 1]
                   + qy * G[1, 2] + qx * G[2, 0] + qy * G[2, 1])
        dot = qw * gw_ + qx * gx_ + qy * gy_ + qz * gz_
        g_quats[n, 0] = (gw_ - qw * dot) / qn
        g_quats[n, 1] = (gx_ - qx * dot) / qn
        g_quats[n, 2] = (gy_ - qy * dot) / qn
        g_quats[n, 3] = (gz_ - qz * dot) / qn


class _Project(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means, quats, scales, Rcw, tcw, opacities, cam, near, far, eps2d, surface):
        mn = np.ascontiguousarray(means.detach().cpu().numpy(), dtype=np.float32)
        qn = np.ascontiguousarray(quats.detach().cpu().numpy(), dtype=np.float32)
        sn = np.ascontiguousarray(scales.detach().cpu().numpy(), dtype=np.float32)
        on = np.ascontiguousarray(opacities.detach().cpu().numpy(), dtype=np.float32)
        R = Rcw.detach().cpu().numpy().astype(np.float64)
        t = tcw.detach().cpu().numpy().astype(np.float64)
        n = mn.shape[0]
        out = np.empty((n, 9), np.float32)
        valid = np.empty(n, np.bool_)
        if n:
            _project_fwd(mn, qn, sn, on, R, t, cam, near, far, eps2d, bool(surface), out, valid)
        ids = np.nonzero(valid)[0]
        sel = out[ids]
        ctx.state = (ids, mn, qn, sn, R, t, cam, eps2d, n)
        ctx.dtypes = (means.dtype, quats.dtype, scales.dtype, Rcw.dtype, tcw.dtype)
        ids_t = torch.from_numpy(ids.astype(np.int64))
        rad_t = torch.from_numpy(np.ascontiguousarray(sel[:, 6]))
        ctx.mark_non_differentiable(ids_t, rad_t)
        dt = means.dtype
        return (ids_t, torch.from_numpy(np.ascontiguousarray(sel[:, 0:2])).to(dt),
                torch.from_numpy(np.ascontiguousarray(sel[:, 2:5])).to(dt),
                torch.from_numpy(np.ascontiguousarray(sel[:, 5])).to(dt), rad_t,
                torch.from_numpy(np.ascontiguousarray(sel[:, 7:9])).to(dt))

    @staticmethod
    def backward(ctx, _g_ids, g_m2d, g_con, g_z, _g_rad, g_sl):
        ids, mn, qn, sn, R, t, cam, eps2d, n = ctx.state
        m = ids.size
        g2d = np.zeros((m, 8), np.float64)
        if g_m2d is not None:
            g2d[:, 0:2] = g_m2d.detach().cpu().numpy()
        if g_con is not None:
            g2d[:, 2:5] = g_con.detach().cpu().numpy()
        if g_z is not None:
            g2d[:, 5] = g_z.detach().cpu().numpy()
        if g_sl is not None:
            g2d[:, 6:8] = g_sl.detach().cpu().numpy()
        gm = np.zeros((m, 3), np.float64)
        gq = np.zeros((m, 4), np.float64)
        gs = np.zeros((m, 3), np.float64)
        gp = np.zeros((m, 12), np.float64)
        if m:
            _project_bwd(ids, mn, qn, sn, R, t, cam, eps2d, g2d, gm, gq, gs, gp)

        dm, dq, ds, dR, dtt = ctx.dtypes

        def scatter(v, width, dt):
            full = np.zeros((n, width), np.float32)
            full[ids] = v
            return torch.from_numpy(full).to(dt)

        gpose = gp.sum(0)
        return (scatter(gm, 3, dm), scatter(gq, 4, dq), scatter(gs, 3, ds),
                torch.from_numpy(gpose[:9].reshape(3, 3)).to(dR), torch.from_numpy(gpose[9:]).to(dtt),
                None, None, None, None, None, None)


def project_numba(means, quats, scales, opacities, camera, T_world_cam, pose_delta=None, near=0.01, far=1e10,
                  eps2d=0.3, depth_mode="surface"):
    """Numba version of :func:`iglnav_geo.render.project.project_gaussians` (same outputs, hand-written backward
    to means, quats, scales and the pose)."""
    from iglnav_geo.render.project import Projected, world_to_cam

    Rcw, tcw, centre = world_to_cam(T_world_cam.to(means.dtype), pose_delta)
    cam = np.array([camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height], np.float64)
    surface = depth_mode == "surface"
    ids, m2d, con, z, rad, sl = _Project.apply(means, quats, scales, Rcw, tcw, opacities, cam, float(near),
                                               float(far), float(eps2d), surface)
    dirs = means[ids] - centre
    dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return Projected(ids, m2d, con, z, rad.detach().numpy().astype(np.int32), dirs, sl if surface else None)

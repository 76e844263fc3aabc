"""Fast CPU projection of 3D Gaussians (EWA splatting): numba kernels, parallel over Gaussians, with a
hand-written backward to the means, quaternions, scales and the pose.

Same maths as :func:`iglnav_geo.render.project.project_gaussians` (the tests hold this path to it, and its pose
gradient to finite differences). The Gaussians' rotations come from :mod:`iglnav_geo.geometry.se3_numba`. Kernels
are compiled on first use and cached on disk (``cache=True``); the compositor they feed is
:mod:`iglnav_geo.render.composite_kernels`.
"""
from __future__ import annotations

import math

import numba
import numpy as np
import torch
from numba import njit, prange

from iglnav_geo.geometry.se3_numba import unit_quat_wxyz, unit_quat_wxyz_to_rot
from iglnav_geo.render.project import ALPHA_MIN, Projected, world_to_cam

# Columns of the per-Gaussian output table of the forward kernel (N, N_OUT) float32, and of its gradient table.
(OUT_U, OUT_V, OUT_CONIC_A, OUT_CONIC_B, OUT_CONIC_C, OUT_DEPTH, OUT_RADIUS, OUT_SLOPE_U, OUT_SLOPE_V) = range(9)
N_OUT = 9
# OUT_U/V: the centre in pixels; OUT_CONIC_A..C: the inverse screen covariance [[a, b], [b, c]]; OUT_DEPTH: camera z;
# OUT_RADIUS: screen radius where alpha falls below 1/255; OUT_SLOPE_U/V: screen slopes of the surface depth.

_THREADING_LAYERS = ["omp", "workqueue", "tbb"]


def prefer_openmp() -> None:
    """Ask numba for OpenMP threads: the TBB beside open3d is older than numba accepts (a NumbaWarning at the first
    parallel call). Numba picks its threading layer at the first parallel launch, so every kernel wrapper calls
    this just before launching, rather than changing the global setting when the module is imported."""
    if numba.config.THREADING_LAYER_PRIORITY != _THREADING_LAYERS:
        numba.config.THREADING_LAYER_PRIORITY = list(_THREADING_LAYERS)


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


@njit(cache=True, fastmath=True, inline="always")
def _ray_limits(cam):
    """gsplat's clamp of x/z and y/z in the perspective Jacobian: the image edges plus 30% of the half field of
    view on each side (any principal point); cam = (fx fy cx cy W H). Returns (lo_x, hi_x, lo_y, hi_y)."""
    fx, fy, cx, cy, W, H = cam[0], cam[1], cam[2], cam[3], cam[4], cam[5]
    mx = 0.3 * 0.5 * W / fx
    my = 0.3 * 0.5 * H / fy
    return -(cx + 0.5) / fx - mx, (W - 0.5 - cx) / fx + mx, -(cy + 0.5) / fy - my, (H - 0.5 - cy) / fy + my


@njit(parallel=True, cache=True, fastmath=True)
def _project_fwd(means, quats_wxyz, scales, opac, Rcw, tcw, cam, near, far, eps2d, surface, out, valid):
    """Per Gaussian (the maths of :func:`iglnav_geo.render.project.project_gaussians`): ``out`` (N, N_OUT) in the
    ``OUT_*`` columns; valid (N,) bool. cam = (fx fy cx cy W H).
    ``surface``: the screen slopes of the surface depth (:func:`iglnav_geo.render.project.depth_slopes`), else 0."""
    fx, fy, cx, cy, W, H = cam[0], cam[1], cam[2], cam[3], cam[4], cam[5]
    lox, hix, loy, hiy = _ray_limits(cam)
    for i in prange(means.shape[0]):
        valid[i] = False
        m0, m1, m2 = means[i, 0], means[i, 1], means[i, 2]
        x = Rcw[0, 0] * m0 + Rcw[0, 1] * m1 + Rcw[0, 2] * m2 + tcw[0]
        y = Rcw[1, 0] * m0 + Rcw[1, 1] * m1 + Rcw[1, 2] * m2 + tcw[1]
        z = Rcw[2, 0] * m0 + Rcw[2, 1] * m1 + Rcw[2, 2] * m2 + tcw[2]
        o = opac[i]
        if not (z > near and z < far and o >= ALPHA_MIN):
            continue
        qw, qx, qy, qz, _ = unit_quat_wxyz(quats_wxyz[i, 0], quats_wxyz[i, 1], quats_wxyz[i, 2], quats_wxyz[i, 3])
        R = unit_quat_wxyz_to_rot(qw, qx, qy, qz)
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
        out[i, OUT_U] = u
        out[i, OUT_V] = v
        out[i, OUT_CONIC_A] = c / det
        out[i, OUT_CONIC_B] = -b / det
        out[i, OUT_CONIC_C] = a / det
        out[i, OUT_DEPTH] = z
        out[i, OUT_RADIUS] = rad
        out[i, OUT_SLOPE_U] = 0.0
        out[i, OUT_SLOPE_V] = 0.0
        if surface:
            sx, sy, _, _, _, smax = _surface_slope(Rcw, R, scales[i, 0], scales[i, 1], scales[i, 2], x, y, z, fx, fy)
            reach = _slope_reach(sx, sy, a, b, c)
            f = smax / reach if reach > smax else 1.0
            out[i, OUT_SLOPE_U] = sx * f
            out[i, OUT_SLOPE_V] = sy * f
        valid[i] = True


@njit(parallel=True, cache=True, fastmath=True)
def _project_bwd(ids, means, quats_wxyz, scales, Rcw, tcw, cam, eps2d, g2d, g_means, g_quats, g_scales, g_pose):
    """Backward of :func:`_project_fwd` for the visible ``ids``: g2d (M, N_OUT) = dL/d(the ``OUT_*`` columns;
    the OUT_RADIUS one unused) ->
    g_means (M, 3), g_quats (M, 4), g_scales (M, 3), g_pose (M, 12) = per-Gaussian dL/dRcw (9, row-major) and
    dL/dtcw (3) (summed by the caller)."""
    fx, fy = cam[0], cam[1]
    lox, hix, loy, hiy = _ray_limits(cam)
    for n in prange(ids.shape[0]):
        i = ids[n]
        m = np.empty(3)
        for k in range(3):
            m[k] = means[i, k]
        p = np.empty(3)
        for r in range(3):
            p[r] = Rcw[r, 0] * m[0] + Rcw[r, 1] * m[1] + Rcw[r, 2] * m[2] + tcw[r]
        x, y, z = p[0], p[1], p[2]
        qw, qx, qy, qz, qn = unit_quat_wxyz(quats_wxyz[i, 0], quats_wxyz[i, 1], quats_wxyz[i, 2], quats_wxyz[i, 3])
        R = unit_quat_wxyz_to_rot(qw, qx, qy, qz)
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
        gu, gv, gz = g2d[n, OUT_U], g2d[n, OUT_V], g2d[n, OUT_DEPTH]
        gA, gB, gC = g2d[n, OUT_CONIC_A], g2d[n, OUT_CONIC_B], g2d[n, OUT_CONIC_C]
        d2 = det * det
        ga = (-gA * c * c + gB * b * c - gC * b * b) / d2
        gb = (2 * gA * b * c - gB * (det + 2 * b * b) + 2 * gC * a * b) / d2
        gc = (-gA * b * b + gB * a * b - gC * a * a) / d2
        # the surface-depth slopes (_surface_slope), then the cap: eff = smax sl / D where D = _slope_reach > smax
        gRc = np.zeros((3, 3))
        gsl = np.zeros(3)
        gp_sl = np.zeros(3)
        G0 = g2d[n, OUT_SLOPE_U]
        G1 = g2d[n, OUT_SLOPE_V]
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
    def forward(ctx, means, quats_wxyz, scales, Rcw, tcw, opacities, cam, near, far, eps2d, surface):
        mn = np.ascontiguousarray(means.detach().cpu().numpy(), dtype=np.float32)
        qn = np.ascontiguousarray(quats_wxyz.detach().cpu().numpy(), dtype=np.float32)
        sn = np.ascontiguousarray(scales.detach().cpu().numpy(), dtype=np.float32)
        on = np.ascontiguousarray(opacities.detach().cpu().numpy(), dtype=np.float32)
        R = Rcw.detach().cpu().numpy().astype(np.float64)
        t = tcw.detach().cpu().numpy().astype(np.float64)
        n = mn.shape[0]
        out = np.empty((n, N_OUT), np.float32)
        valid = np.empty(n, np.bool_)
        if n:
            prefer_openmp()
            _project_fwd(mn, qn, sn, on, R, t, cam, near, far, eps2d, bool(surface), out, valid)
        ids = np.nonzero(valid)[0]
        sel = out[ids]
        ctx.state = (ids, mn, qn, sn, R, t, cam, eps2d, n)
        ctx.dtypes = (means.dtype, quats_wxyz.dtype, scales.dtype, Rcw.dtype, tcw.dtype)
        ids_t = torch.from_numpy(ids.astype(np.int64))
        rad_t = torch.from_numpy(np.ascontiguousarray(sel[:, OUT_RADIUS]))
        ctx.mark_non_differentiable(ids_t, rad_t)
        dt = means.dtype

        def column(a, b):
            return torch.from_numpy(np.ascontiguousarray(sel[:, a:b])).to(dt)

        return (ids_t, column(OUT_U, OUT_V + 1), column(OUT_CONIC_A, OUT_CONIC_C + 1),
                column(OUT_DEPTH, OUT_DEPTH + 1)[:, 0], rad_t, column(OUT_SLOPE_U, OUT_SLOPE_V + 1))

    @staticmethod
    def backward(ctx, _g_ids, g_m2d, g_con, g_z, _g_rad, g_sl):
        ids, mn, qn, sn, R, t, cam, eps2d, n = ctx.state
        m = ids.size
        g2d = np.zeros((m, N_OUT), np.float64)
        if g_m2d is not None:
            g2d[:, OUT_U:OUT_V + 1] = g_m2d.detach().cpu().numpy()
        if g_con is not None:
            g2d[:, OUT_CONIC_A:OUT_CONIC_C + 1] = g_con.detach().cpu().numpy()
        if g_z is not None:
            g2d[:, OUT_DEPTH] = g_z.detach().cpu().numpy()
        if g_sl is not None:
            g2d[:, OUT_SLOPE_U:OUT_SLOPE_V + 1] = g_sl.detach().cpu().numpy()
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


def project_numba(means, quats_wxyz, scales, opacities, camera, T_world_cam, pose_delta=None, near=0.01, far=1e10,
                  eps2d=0.3, depth_mode="surface"):
    """Numba version of :func:`iglnav_geo.render.project.project_gaussians` (same outputs, hand-written backward
    to means, quats, scales and the pose)."""

    Rcw, tcw, centre = world_to_cam(T_world_cam.to(means.dtype), pose_delta)
    cam = np.array([camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height], np.float64)
    surface = depth_mode == "surface"
    ids, m2d, con, z, rad, sl = _Project.apply(means, quats_wxyz, scales, Rcw, tcw, opacities, cam, float(near),
                                               float(far), float(eps2d), surface)
    dirs = means[ids] - centre
    dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return Projected(ids, m2d, con, z, rad.detach().numpy().astype(np.int32), dirs, sl if surface else None)

"""Photometric + depth pose refinement through the differentiable renderer (the fine localizer's "polish")."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.errors import CameraError, ConfigError


@dataclass
class RefineConfig(ConfigBase):
    # coarse to fine: (method, render scale as a fraction of the camera's resolution, iterations, bound on the
    # correction in metres / radians); each stage starts from the previous stage's pose. "icp" (needs the target
    # depth, else skipped): the depth back-projected at that scale registered point-to-plane to the Gaussian
    # centres (Tukey-robust, Open3D; the bound is the correspondence distance, then a quarter of it): the widest
    # basin, no rendering, under a second. "adam": robust first-order
    # steps from far on the renderer's gradient; "lbfgs": quasi-Newton with a strong-Wolfe line search; "gn":
    # Levenberg-Marquardt on the same robust residuals (IRLS weights), the 6 Jacobian columns of the rendered colour
    # and depth by central differences: it copes with the coupling of rotation and translation for the last
    # millimetres. The bound b enters as xi = b tanh(z / b) (Adam, L-BFGS) or caps each step (GN).
    stages: tuple = (("icp", 0.5, 30, 0.15), ("adam", 0.5, 30, 0.3), ("gn", 0.5, 8, 0.05), ("gn", 1.0, 4, 0.02))
    gn_step: float = 1e-3       # GN: finite-difference step on the tangent (metres / radians)
    lr: float = 1e-2            # Adam: initial step on the tangent, decays geometrically ...
    lr_end: float = 1e-3        # ... to this at the stage's last step
    lbfgs_lr: float = 0.1       # L-BFGS: first step length (L1 of the tangent) and line-search scale
    w_rgb: float = 1.0          # weight of the colour residual (colour in [0, 1])
    w_depth: float = 5.0        # weight of the depth residual (metres)
    charbonnier: float = 0.01   # residuals enter as sqrt(r^2 + c^2) - c (a smooth L1)
    depth_cutoff: float = 0.3   # depth residuals above this (m) are ignored (occlusions, misregistration)
    min_alpha: float = 0.5      # pixels the map covers less than this are ignored
    backend: str = "auto"       # renderer backend (see iglnav_geo.render.rasterize)
    depth_mode: str = "surface"  # the renderer's depth (see rasterize): "surface" or "centre" (classic; gsplat)
    # once an "icp" stage has registered the depth, the "adam" / "lbfgs" stages (the steps from far, for targets
    # without depth) are skipped, and so are the "gn" stages unless photometric_after_icp
    photometric_after_icp: bool = False
    cull_margin: Optional[float] = 0.3   # render only the Gaussians inside the view at T_init widened by this angle
    #                                     (radians, each side), plus those within 0.3 m of the camera plane; None:
    #                                     render all (the projection of the whole map dominates the render time)


def _prepare_targets(camera, rgb, depth, scale):
    import cv2

    rgb = np.asarray(rgb)
    if rgb.shape[:2] != (camera.height, camera.width):
        raise CameraError(f"target image is {rgb.shape[1]}x{rgb.shape[0]}", "rgb",
                          f"{camera.width}x{camera.height} to match the camera")
    rgb = rgb.astype(np.float32) / (255.0 if rgb.dtype == np.uint8 else 1.0)
    cam = camera if scale == 1.0 else camera.scaled(scale)
    if cam is not camera:
        rgb = cv2.resize(rgb, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
    d = None
    if depth is not None:
        d = np.asarray(depth, dtype=np.float32)
        if d.shape != (camera.height, camera.width):
            raise CameraError(f"target depth is {d.shape[1]}x{d.shape[0]}", "depth",
                              f"{camera.width}x{camera.height} to match the camera")
        if cam is not camera:
            d = cv2.resize(d, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST)
    return cam, rgb, d


STAGE_METHODS = ("icp", "adam", "lbfgs", "gn")


def cull_to_view(g, camera, T, margin):
    """The Gaussians a camera near ``T`` can see: inside the view cone widened by ``margin`` radians each side, or
    within 0.3 m of the camera plane (a translation of the pose can bring those into view)."""
    import torch

    R = torch.tensor(np.array(T[:3, :3]), dtype=g.means.dtype)
    t = torch.tensor(np.array(T[:3, 3]), dtype=g.means.dtype)
    pc = (g.means - t) @ R                       # world -> camera: R^T (p - t), row-wise
    z = pc[:, 2]
    zs = z.clamp_min(1e-6)
    tx = math.tan(min(math.atan(0.5 * camera.width / camera.fx) + margin, 1.5))
    ty = math.tan(min(math.atan(0.5 * camera.height / camera.fy) + margin, 1.5))
    keep = ((z > 0) & ((pc[:, 0] / zs).abs() < tx) & ((pc[:, 1] / zs).abs() < ty)) | (z.abs() < 0.3)
    idx = torch.nonzero(keep).squeeze(1)     # one index for every field (a boolean mask is resolved per field)
    if len(idx) == len(keep):
        return g
    return type(g)(**{k: (None if v is None else v.index_select(0, idx)) for k, v in vars(g).items()})


def pose_refine_photometric(gaussians, camera, T_init, rgb, depth=None, iters: Optional[int] = None,
                            config: Optional[RefineConfig] = None, callback=None):
    """Refine ``T_init`` (4, 4 camera-to-world) so the map matches the photo ``rgb`` (H, W, 3, uint8 or float in
    [0, 1]) and, if given, ``depth`` (H, W, metres, 0 invalid), both from ``camera``.

    Despite the name, with depth the default is *geometric*: it registers the back-projected depth to the Gaussian
    centres (point-to-plane ICP, the "icp" stage) and stops there (see ``RefineConfig.photometric_after_icp``).
    Without depth (or when ICP finds too few correspondences) it minimises
    ``w_rgb * mean rho(I_r - I) + w_depth * mean rho(D_r - D)`` (rho:
    Charbonnier, a smooth L1) over pixels the map covers, on the right-perturbation tangent ``xi``
    (``T = T_init @ exp(xi)``), through the differentiable renderer: Adam from far, then Levenberg-Marquardt.
    Returns ``(T (4, 4) float64, info)``: ``info["loss"]`` is one history over all stages in order, and mixes
    two kinds of number: an ICP pass appends its inlier RMSE (metres), a rendering stage appends its objective
    above (unitless) per evaluation; ``info["icp_aligned"]`` says whether ICP registered the depth (then the
    history is ICP's alone by default); ``info["config"]`` is the resolved config.
    """
    import torch

    cfg = config or RefineConfig()
    if iters is not None:  # the same number of iterations in every stage
        cfg = replace(cfg, stages=tuple((m, s, int(iters), b) for m, s, _, b in cfg.stages))
    for st in cfg.stages:
        if (len(st) != 4 or st[0] not in STAGE_METHODS or not 0 < float(st[1]) <= 1 or int(st[2]) < 0
                or not float(st[3]) > 0):
            raise ConfigError(f"refinement stage {st!r}", "RefineConfig.stages",
                              "(method 'icp' | 'adam' | 'lbfgs' | 'gn', scale in (0, 1], iterations >= 0, bound > 0)")
    g = gaussians if isinstance(gaussians.means, torch.Tensor) else gaussians.to_torch()
    g = type(g)(**{k: (None if v is None else v.detach()) for k, v in vars(g).items()})
    T = np.asarray(T_init, dtype=np.float64)
    if cfg.cull_margin is not None:
        g = cull_to_view(g, camera, T, float(cfg.cull_margin))
    losses: list = []
    aligned = False  # an "icp" stage registered the depth
    for method, scale, n_it, bound in cfg.stages:
        cam, tgt_rgb, tgt_d = _prepare_targets(camera, rgb, depth, float(scale))
        if method == "icp":
            if tgt_d is not None:
                T, ok = _refine_icp(g, cam, T, tgt_d, int(n_it), float(bound), losses)
                aligned = aligned or ok
            continue
        if aligned and (method in ("adam", "lbfgs") or not cfg.photometric_after_icp):
            continue
        stage = _refine_gn if method == "gn" else _refine_stage
        T = stage(g, cam, T, torch.from_numpy(tgt_rgb), torch.from_numpy(tgt_d) if tgt_d is not None else None,
                          cfg, method, int(n_it), float(bound), losses, callback)
    info = {"loss": losses, "config": cfg.to_dict(), "evaluations": len(losses), "icp_aligned": aligned}
    return T, info


def _refine_stage(g, cam, T_start, I, D, cfg, method, iters, bound, losses, callback):
    import torch

    from iglnav_geo.geometry.se3 import se3_exp
    from iglnav_geo.render.rasterize import rasterize

    T0 = torch.as_tensor(T_start, dtype=torch.float32)
    z = torch.zeros(6, requires_grad=True)
    b = bound
    c = cfg.charbonnier

    def objective():
        xi = b * torch.tanh(z / b)
        r, d, a, _ = rasterize(g, cam, T0, pose_delta=xi, backend=cfg.backend, depth_mode=cfg.depth_mode)
        cover = (a.detach() > cfg.min_alpha)
        n = cover.sum().clamp_min(1)
        rho = torch.sqrt((r - I) ** 2 + c * c) - c
        loss = cfg.w_rgb * (rho.sum(-1) * cover).sum() / (3 * n)
        if D is not None and cfg.w_depth > 0:
            res = d - D
            m = cover & (D > 0) & (res.detach().abs() < cfg.depth_cutoff)
            loss = loss + cfg.w_depth * ((torch.sqrt(res ** 2 + c * c) - c) * m).sum() / m.sum().clamp_min(1)
        return loss

    if method == "lbfgs":
        opt = torch.optim.LBFGS([z], lr=cfg.lbfgs_lr, max_iter=iters, max_eval=int(iters * 1.5) + 1,
                                history_size=10, tolerance_grad=1e-9, tolerance_change=1e-12,
                                line_search_fn="strong_wolfe")

        def closure():
            opt.zero_grad()
            loss = objective()
            loss.backward()
            losses.append(float(loss.detach()))
            if callback is not None:
                callback(len(losses) - 1, losses[-1])
            return loss

        if iters > 0:
            opt.step(closure)
    else:
        opt = torch.optim.Adam([z], lr=cfg.lr)
        gamma = (cfg.lr_end / cfg.lr) ** (1.0 / max(iters - 1, 1))
        sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma)
        for it in range(iters):
            opt.zero_grad()
            loss = objective()
            loss.backward()
            opt.step()
            sched.step()
            losses.append(float(loss.detach()))
            if callback is not None:
                callback(it, losses[-1])
    xi = (b * torch.tanh(z.detach().double() / b)).numpy()
    return np.asarray(T_start, dtype=np.float64) @ se3_exp(xi)


def _refine_gn(g, cam, T_start, I, D, cfg, method, iters, bound, losses, callback):
    """Levenberg-Marquardt on the pose: residuals r = [colour (3 per pixel), sqrt(w_depth) depth] over the pixels
    covered at the current pose, Charbonnier weights (IRLS), Jacobian by central differences of the renders."""
    import torch

    from iglnav_geo.geometry.se3 import se3_exp
    from iglnav_geo.render.rasterize import rasterize

    c = cfg.charbonnier
    h = cfg.gn_step
    Inp = I.numpy().astype(np.float64)
    Dnp = None if D is None else D.numpy().astype(np.float64)

    def render(T):
        with torch.no_grad():
            r, d, a, _ = rasterize(g, cam, torch.as_tensor(T, dtype=torch.float32), backend=cfg.backend,
                                   depth_mode=cfg.depth_mode)
        return r.numpy().astype(np.float64), d.numpy().astype(np.float64), a.numpy()

    def residuals(r, d, mask_c, mask_d):
        parts = [np.sqrt(cfg.w_rgb) * (r - Inp)[mask_c].reshape(-1)]
        if mask_d is not None:
            parts.append(np.sqrt(cfg.w_depth) * (d - Dnp)[mask_d])
        return np.concatenate(parts)

    def robust_loss(res, n_c, n_d):
        rho = np.sqrt(res ** 2 + c * c) - c
        k = 3 * n_c
        loss = rho[:k].sum() / max(k, 1)
        if n_d:
            loss += rho[k:].sum() / n_d
        return loss

    T = np.asarray(T_start, dtype=np.float64)
    lam = 1e-3
    r0, d0, a0 = render(T)
    for it in range(iters):
        mask_c = a0 > cfg.min_alpha
        mask_d = None
        if Dnp is not None and cfg.w_depth > 0:
            mask_d = mask_c & (Dnp > 0) & (np.abs(d0 - Dnp) < cfg.depth_cutoff)
        n_c, n_d = int(mask_c.sum()), (0 if mask_d is None else int(mask_d.sum()))
        if n_c == 0:
            break
        res = residuals(r0, d0, mask_c, mask_d)
        loss0 = robust_loss(res, n_c, n_d)
        losses.append(float(loss0))
        if callback is not None:
            callback(len(losses) - 1, losses[-1])
        J = _central_jacobian(lambda Tp: residuals(*render(Tp)[:2], mask_c, mask_d), T, h, res.size)
        # IRLS weights of the Charbonnier loss, normalised like the loss (colour and depth terms are means)
        w = 1.0 / np.sqrt(res ** 2 + c * c)
        w[:3 * n_c] /= max(3 * n_c, 1)
        if n_d:
            w[3 * n_c:] /= n_d
        H = J.T @ (J * w[:, None])
        gvec = J.T @ (w * res)
        accepted = False
        for _ in range(6):
            step = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), gvec)
            m = np.abs(step).max()
            if m > bound:
                step *= bound / m
            Tn = T @ se3_exp(step)
            rn, dn, an = render(Tn)
            loss_n = robust_loss(residuals(rn, dn, mask_c, mask_d), n_c, n_d)
            if loss_n < loss0:
                T, r0, d0, a0 = Tn, rn, dn, an
                lam = max(lam / 3, 1e-6)
                accepted = True
                break
            lam *= 10
        if not accepted or np.abs(step).max() < 1e-5:
            break
    return T


def _central_jacobian(residual_at, T: np.ndarray, h: float, n: int) -> np.ndarray:
    """(n, 6) central differences of ``residual_at(T Exp(+-h e_k))`` over the six pose directions."""
    from iglnav_geo.geometry.se3 import se3_exp

    J = np.empty((n, 6))
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        J[:, k] = (residual_at(T @ se3_exp(e)) - residual_at(T @ se3_exp(-e))) / (2 * h)
    return J


def _refine_icp(g, cam, T_start, D, iters, max_dist, losses):
    """Geometric pre-alignment: the target depth, back-projected at the current pose, registered to the Gaussian
    centres by point-to-plane ICP (normals: the Gaussians' shortest axis; Tukey-robust, correspondences within
    ``max_dist`` then ``max_dist / 4``). Depth alone has a much wider basin than colour. Appends the final inlier
    RMSE to ``losses``; skipped (pose unchanged) when too few depth pixels or map points."""
    import open3d as o3d

    D = np.asarray(D, dtype=np.float64)
    pts = cam.backproject_depth(D)[D > 0]
    mu = g.means.detach().numpy().astype(np.float64)
    if len(pts) < 100 or len(mu) < 100 or iters == 0:
        return T_start, False
    from iglnav_geo.geometry.se3 import quat_wxyz_to_rot

    R = quat_wxyz_to_rot(g.quats.detach().numpy())   # column j: the Gaussian's local axis j in the world
    axis = np.argmin(np.abs(g.scales.detach().numpy()), axis=1)
    normals = R[np.arange(len(mu)), :, axis]
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(mu))
    tgt.normals = o3d.utility.Vector3dVector(normals)
    reg = o3d.pipelines.registration
    T = np.asarray(T_start, dtype=np.float64)
    ok = False
    for dist in (max_dist, max_dist / 4):
        est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=dist / 2))
        res = reg.registration_icp(src, tgt, dist, T, est, reg.ICPConvergenceCriteria(max_iteration=iters))
        if len(res.correspondence_set) < 100:
            break
        T = np.array(res.transformation, dtype=np.float64)
        losses.append(float(res.inlier_rmse))
        ok = True
    return T, ok

"""``rasterize``: the functional renderer (tensors in, ``(rgb, depth, alpha, meta)`` out)."""
from __future__ import annotations

import warnings
from typing import Optional

import numpy as np
import torch

from iglnav_geo.errors import CameraError, ConfigError, PoseError
from iglnav_geo.geometry.sh import SH_C0
from iglnav_geo.render.project import TILE, eval_sh, project_gaussians, tile_grid, tile_rects

BACKENDS = ("auto", "numba", "torch", "gsplat")
DEPTH_MODES = ("surface", "centre")


def _numba_ok() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_backend(backend: str, device: torch.device, depth_mode: str = "surface") -> str:
    if backend not in BACKENDS:
        raise ConfigError(f"unknown render backend '{backend}'", "backend", f"one of {', '.join(BACKENDS)}")
    if backend == "gsplat" and depth_mode != "centre":
        raise ConfigError("the gsplat backend renders each Gaussian at its centre's depth", "backend",
                          "depth_mode='centre' with backend 'gsplat', or backend 'numba' / 'torch'")
    if backend == "auto":
        if device.type == "cuda" and depth_mode == "centre":
            from iglnav_geo.render.gsplat_backend import available

            if available():
                return "gsplat"
        if _numba_ok():
            return "numba"
        warnings.warn("numba is not installed: rendering with the slow pure-torch reference", RuntimeWarning)
        return "torch"
    if backend == "numba" and not _numba_ok():
        warnings.warn("numba is not installed: rendering with the slow pure-torch reference", RuntimeWarning)
        return "torch"
    return backend


def _as_torch(gaussians, device=None):
    m = gaussians.means
    if isinstance(m, torch.Tensor):
        return gaussians
    return gaussians.to_torch(device=device or "cpu")


def rasterize(gaussians, camera, T_world_cam, *, backend: str = "auto", background=None, near: float = 0.01,
              far: float = 1e10, pose_delta: Optional[torch.Tensor] = None, colors: Optional[torch.Tensor] = None,
              eps2d: float = 0.3, frozen: Optional[dict] = None, depth_mode: str = "surface"):
    """Render colour, expected depth and alpha of Gaussians seen by ``camera`` at ``T_world_cam``.

    gaussians:   :class:`iglnav_geo.gaussians.types.Gaussians` (torch tensors, or numpy: converted, no gradients)
                 means (N, 3), quats (N, 4) wxyz, scales (N, 3) linear, opacities (N,) in [0, 1], sh (N, K, 3)
    camera:      :class:`iglnav_geo.geometry.camera.Camera` (any intrinsics; pixel centres at integers)
    T_world_cam: (4, 4) camera-to-world, torch tensor (or array)
    pose_delta:  optional (6,) tensor (rho, phi): renders at ``T_world_cam @ exp(pose_delta)``; give it
                 ``requires_grad`` (value zero) to get the pose gradient in the tangent space at the estimate
    colors:      optional (N, 3) per-Gaussian colour overriding the SH (e.g. features; any channel count C)
    background:  (3,) colour (or (C,)) behind the Gaussians, default black
    backend:     "auto" (gsplat on CUDA if installed and depth_mode is "centre", else numba, else torch), "numba",
                 "torch" (reference), "gsplat"
    frozen:      the ``meta`` of an earlier call: reuse its visible set and depth-sorted tile lists (torch backend;
                 for finite-difference checks with the depth order frozen)
    depth_mode:  "surface" (default): each Gaussian contributes, at a pixel, the depth where that pixel's ray meets
                 its density maximum (for a flat Gaussian: the ray-plane intersection), linearised across its
                 footprint; "centre": its centre's depth at every pixel (classic 3DGS; what gsplat renders). On
                 slanted surfaces "centre" renders too near (the nearest disc of a pixel's footprint wins): measured
                 about 1 cm on the Replica office at 300x170.

    Returns rgb (H, W, 3), depth (H, W), alpha (H, W) and meta. ``depth`` is the *normalised* expected depth
    ``sum_i w_i z_i / alpha`` (0 where alpha < 1e-6); the un-normalised ``sum_i w_i z_i`` is ``meta["depth_sum"]``.
    z is the camera-frame z (metres, as depth images store it).
    """
    g, T = _checked_inputs(gaussians, camera, T_world_cam, depth_mode)
    dev = g.means.device
    be = resolve_backend(backend, dev, depth_mode)
    if be == "gsplat":
        from iglnav_geo.render.gsplat_backend import rasterize_gsplat

        return rasterize_gsplat(g, camera, T, background=background, near=near, far=far, pose_delta=pose_delta,
                                colors=colors, eps2d=eps2d)
    if dev.type != "cpu":  # the CPU kernels on GPU tensors: render on the CPU, results (and gradients) move back
        def cpu(t):
            return None if t is None else t.to("cpu")

        rgb, depth, alpha, meta = rasterize(
            type(g)(**{k: cpu(v) for k, v in vars(g).items()}), camera, T.cpu(), backend=be, background=background,
            near=near, far=far, pose_delta=cpu(pose_delta), colors=cpu(colors), eps2d=eps2d, frozen=frozen,
            depth_mode=depth_mode)
        return rgb.to(dev), depth.to(dev), alpha.to(dev), meta

    if frozen is not None:
        be = "torch"
    pr = _project(g, camera, T, be, pose_delta=pose_delta, near=near, far=far, eps2d=eps2d, frozen=frozen,
                  depth_mode=depth_mode)
    col = _colours(g, pr, colors)
    c_sum, d_sum, alpha, offsets, flat = _composite(be, pr, col, g.opacities[pr.ids], camera, frozen)
    return _finish(c_sum, d_sum, alpha, background, g.means, be, pr, offsets, flat)


def _checked_inputs(gaussians, camera, T_world_cam, depth_mode: str):
    """The Gaussians as torch tensors and ``T_world_cam`` as a tensor of their device and dtype, after checking the
    depth mode, the means' shape, the camera and the pose."""
    if depth_mode not in DEPTH_MODES:
        raise ConfigError(f"unknown depth mode '{depth_mode}'", "depth_mode", f"one of {', '.join(DEPTH_MODES)}")
    g = _as_torch(gaussians)
    means = g.means
    if means.ndim != 2 or means.shape[1] != 3:
        raise ConfigError(f"Gaussian means have shape {tuple(means.shape)}", "gaussians.means", "(N, 3)")
    if not hasattr(camera, "fx"):
        raise CameraError(f"camera is a {type(camera).__name__}", "camera", "an iglnav_geo Camera")
    T = torch.as_tensor(np.asarray(T_world_cam) if not isinstance(T_world_cam, torch.Tensor) else T_world_cam)
    if T.shape != (4, 4) or not torch.isfinite(T).all():
        raise PoseError(f"T_world_cam has shape {tuple(T.shape)} or non-finite values", "T_world_cam",
                        "a finite 4x4 camera-to-world matrix")
    return g, T.to(device=means.device, dtype=means.dtype)


def _project(g, camera, T, be: str, *, pose_delta, near: float, far: float, eps2d: float, frozen, depth_mode: str):
    """Project the Gaussians (the numba kernel, or the torch reference; ``frozen``: its visible set)."""
    if frozen is not None:
        return project_gaussians(g.means, g.quats, g.scales, camera, T, pose_delta=pose_delta, near=near, far=far,
                                 eps2d=eps2d, opacities=g.opacities, force_ids=frozen["ids"], depth_mode=depth_mode)
    if be == "numba":
        from iglnav_geo.render.project_kernels import project_numba

        return project_numba(g.means, g.quats, g.scales, g.opacities, camera, T, pose_delta=pose_delta, near=near,
                             far=far, eps2d=eps2d, depth_mode=depth_mode)
    return project_gaussians(g.means, g.quats, g.scales, camera, T, pose_delta=pose_delta, near=near, far=far,
                             eps2d=eps2d, opacities=g.opacities, depth_mode=depth_mode)


def _colours(g, pr, colors: Optional[torch.Tensor]) -> torch.Tensor:
    """The visible Gaussians' colours: ``colors`` when given, else their SH seen along their view directions."""
    if colors is not None:
        return colors[pr.ids]
    if g.sh.shape[1] == 1:  # view-independent: no directions needed
        return (g.sh[pr.ids, 0] * SH_C0 + 0.5).clamp_min(0.0)
    return eval_sh(g.sh[pr.ids], pr.dirs)


def _composite(be: str, pr, col: torch.Tensor, opac: torch.Tensor, camera, frozen):
    """Bin the projected Gaussians into depth-sorted tile lists and alpha-composite them: ``(colour sum, depth sum,
    alpha, tile offsets, tile ids)``; the numba kernel composites three channels at a time."""
    H, W = camera.height, camera.width
    ntx, nty = tile_grid(W, H, TILE)
    rects = tile_rects(pr.means2d.detach().cpu().numpy(), pr.radii, W, H, TILE)
    depths_np = pr.depths.detach().cpu().numpy().astype(np.float32)
    if be != "numba":
        from iglnav_geo.render.project import bin_tiles_numpy
        from iglnav_geo.render.reference import composite_torch

        if frozen is not None:
            offsets, flat = frozen["tile_offsets"], frozen["tile_ids"]
        else:
            offsets, flat = bin_tiles_numpy(rects, depths_np, ntx, nty)
        c_sum, d_sum, alpha = composite_torch(pr.means2d, pr.conics, col, opac, pr.depths, offsets, flat, W, H,
                                              depth_slopes=pr.depth_slopes)
        return c_sum, d_sum, alpha, offsets, flat
    from iglnav_geo.render.composite_kernels import bin_tiles, composite_numba

    offsets, flat = bin_tiles(rects, depths_np, ntx, nty)
    if col.shape[1] == 3:
        c_sum, d_sum, alpha = composite_numba(pr.means2d, pr.conics, col, opac, pr.depths, pr.radii, offsets,
                                              flat, W, H, pr.depth_slopes)
        return c_sum, d_sum, alpha, offsets, flat
    parts = []  # feature rendering: three channels at a time
    for i in range(0, col.shape[1], 3):
        ch = col[:, i:i + 3]
        pad = 3 - ch.shape[1]
        if pad:
            ch = torch.cat([ch, ch.new_zeros(ch.shape[0], pad)], 1)
        c_part, d_sum, alpha = composite_numba(pr.means2d, pr.conics, ch, opac, pr.depths, pr.radii, offsets,
                                               flat, W, H, pr.depth_slopes)
        parts.append(c_part[..., :3 - pad])
    return torch.cat(parts, -1), d_sum, alpha, offsets, flat


def _finish(c_sum, d_sum, alpha, background, means: torch.Tensor, be: str, pr, offsets, flat):
    """``(rgb, depth, alpha, meta)``: the background (in the means' dtype) behind the Gaussians, the depth
    normalised by alpha."""
    if background is not None:
        bg = torch.as_tensor(background, dtype=means.dtype, device=means.device).reshape(-1)
        rgb = c_sum + (1.0 - alpha)[..., None] * bg
    else:
        rgb = c_sum
    valid = alpha > 1e-6
    depth = torch.where(valid, d_sum / torch.where(valid, alpha, torch.ones_like(alpha)), torch.zeros_like(d_sum))
    meta = {"backend": be, "depth_sum": d_sum, "ids": pr.ids, "means2d": pr.means2d, "radii": pr.radii,
            "n_visible": int(pr.ids.numel()), "n_intersections": int(flat.size), "tile_offsets": offsets,
            "tile_ids": flat}
    return rgb, depth, alpha, meta

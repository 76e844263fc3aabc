"""Optional gsplat backend (CUDA only). Never the only path: ``rasterize(backend="auto")`` picks it only when the
tensors are on a CUDA device, gsplat imports *and* ``depth_mode="centre"`` (gsplat renders each Gaussian at its
centre's depth; the default surface depth stays on the CPU kernels); the CUDA tests skip without CUDA.

Conventions bridged here: gsplat puts pixel centres at half-integers (pixel i spans [i, i + 1)), this project at
integers, so the principal point is shifted by +0.5; gsplat takes world-to-camera ``viewmats``.
"""
from __future__ import annotations


def available() -> bool:
    try:
        import torch

        if not torch.cuda.is_available():
            return False
        import gsplat  # noqa: F401
    except Exception:  # gsplat raises assorted errors when its CUDA extension cannot load
        return False
    return True


def rasterize_gsplat(g, camera, T_world_cam, *, background=None, near=0.01, far=1e10, pose_delta=None,
                     colors=None, eps2d=0.3):
    """Same contract as :func:`iglnav_geo.render.rasterize.rasterize` (meta differs: gsplat's own, plus keys
    ``backend`` and ``depth_sum``)."""
    import torch

    from iglnav_geo.errors import ConfigError
    from iglnav_geo.geometry import se3_torch

    if not available():  # before importing gsplat: without it that import is a ModuleNotFoundError
        raise ConfigError("the gsplat backend needs CUDA and the gsplat package", "backend",
                          "backend 'numba' or 'torch' on this machine")
    from gsplat import rasterization
    dev = g.means.device
    T = T_world_cam.to(device=dev, dtype=g.means.dtype)
    if pose_delta is not None:
        T = se3_torch.perturb(T, pose_delta.to(device=dev, dtype=T.dtype))
    R = T[:3, :3]
    viewmat = torch.eye(4, device=dev, dtype=T.dtype)
    viewmat = torch.cat([torch.cat([R.T, -(R.T @ T[:3, 3])[:, None]], 1), viewmat[3:]], 0)
    K = torch.tensor([[camera.fx, 0.0, camera.cx + 0.5], [0.0, camera.fy, camera.cy + 0.5], [0.0, 0.0, 1.0]],
                     device=dev, dtype=T.dtype)
    if colors is not None:
        col, sh_degree = colors, None
    else:
        col, sh_degree = g.sh, g.sh_degree
    out, alphas, meta = rasterization(g.means, g.quats, g.scales, g.opacities, col, viewmat[None], K[None],
                                      camera.width, camera.height, near_plane=near, far_plane=far, eps2d=eps2d,
                                      sh_degree=sh_degree, render_mode="RGB+D", packed=False)
    alpha = alphas[0, ..., 0]
    c = out[0, ..., :-1]
    d_sum = out[0, ..., -1]
    if background is not None:  # applied here: gsplat's backgrounds would also fill the depth channel
        c = c + (1.0 - alpha)[..., None] * torch.as_tensor(background, device=dev, dtype=c.dtype).reshape(-1)
    valid = alpha > 1e-6
    depth = torch.where(valid, d_sum / torch.where(valid, alpha, torch.ones_like(alpha)), torch.zeros_like(d_sum))
    meta = dict(meta)
    meta.update(backend="gsplat", depth_sum=d_sum)
    return c, depth, alpha, meta

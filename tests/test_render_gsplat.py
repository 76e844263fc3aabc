"""The optional gsplat backend (CUDA only) against the CPU reference: same images, same pose gradient. The CUDA
tests skip where torch has no CUDA or gsplat does not import (everywhere CI runs on CPU); the refusal of gsplat with
surface depth runs everywhere. gsplat renders each Gaussian at its centre's
depth, so the comparison is in ``depth_mode="centre"``."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from test_render_core import CAM, pose_looking_at, random_scene


def _gsplat_or_skip():
    from iglnav_geo.render.gsplat_backend import available

    if not available():
        pytest.skip("gsplat backend needs CUDA and the gsplat package")


def test_gsplat_matches_reference_images_and_pose_gradient(rng):
    _gsplat_or_skip()
    from iglnav_geo.render import rasterize

    g = random_scene(rng, sh_degree=0)
    T = torch.as_tensor(pose_looking_at(np.array([0.3, -0.2, -0.4]), [0, 0, 2.5]), dtype=torch.float32)
    out = {}
    for be, dev in (("torch", "cpu"), ("gsplat", "cuda")):
        gd = type(g)(**{k: (None if v is None else v.detach().to(dev)) for k, v in vars(g).items()})
        xi = torch.zeros(6, device=dev, requires_grad=True)
        rgb, depth, alpha, meta = rasterize(gd, CAM, T.to(dev), backend=be, pose_delta=xi, depth_mode="centre")
        loss = rgb.sum() + depth.sum() + alpha.sum()
        loss.backward()
        assert meta["backend"] == be
        out[be] = [t.detach().cpu() for t in (rgb, depth, alpha, xi.grad)]
    (r0, d0, a0, g0), (r1, d1, a1, g1) = out["torch"], out["gsplat"]
    assert (a0 > 0.5).float().mean() > 0.3
    # gsplat's tiles and thresholds follow the same rules; allow a little for its float32 CUDA arithmetic
    torch.testing.assert_close(a1, a0, rtol=0, atol=1e-2)
    torch.testing.assert_close(r1, r0, rtol=0, atol=1e-2)
    both = (a0 > 0.5) & (a1 > 0.5)
    torch.testing.assert_close(d1[both], d0[both], rtol=0, atol=1e-2)
    assert float((g1 - g0).norm() / g0.norm()) < 0.05, (g0, g1)


def test_gsplat_auto_selection(rng):
    _gsplat_or_skip()
    from iglnav_geo.render import rasterize

    g = random_scene(rng, n=50, sh_degree=0)
    gd = type(g)(**{k: (None if v is None else v.detach().cuda()) for k, v in vars(g).items()})
    T = torch.eye(4, device="cuda")
    assert rasterize(gd, CAM, T, depth_mode="centre")[3]["backend"] == "gsplat"
    assert rasterize(gd, CAM, T)[3]["backend"] == "numba"       # surface depth: the CPU kernels, never gsplat


def test_gsplat_with_surface_depth_is_refused_everywhere(rng):
    """The refusal needs neither CUDA nor gsplat: it is decided before the backend is touched."""
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.render import rasterize

    g = random_scene(rng, n=20, sh_degree=0)
    with pytest.raises(ConfigError, match="centre's depth"):
        rasterize(g, CAM, torch.eye(4), backend="gsplat")             # depth_mode "surface", the default

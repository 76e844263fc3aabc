"""Training: the rendering loss back-propagates through the renderer into the predictor and can be descended."""
from __future__ import annotations

import math

import numpy as np
import pytest

import torch
import open3d  # noqa: F401


@pytest.mark.slow
def test_few_steps_on_one_simulated_triple_reduce_the_loss():
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.networks.gaussian_predictor import GaussianPredictor, PredictorConfig
    from iglnav_geo.pipelines.train_gaussians import TrainConfig, _ssim, render_loss, sample_views
    from iglnav_geo.sim import load_scene
    from iglnav_geo.sim.navigable import build_navgrid
    from iglnav_geo.sim.sensor import Sensor

    cfg = TrainConfig(width=64, height=48, stride=4, feature_dim=4)
    cam = Camera.from_hfov(cfg.width, cfg.height, math.radians(cfg.hfov_deg))
    scene = load_scene("builtin:apartment-101")
    grid = build_navgrid(scene, 0.2, 1.5)
    sensor = Sensor(scene, cam)
    rng = np.random.default_rng(4)
    for _ in range(20):  # a triple whose context frames see mostly valid depth
        ctx, tgt = sample_views(scene, grid, rng, cfg)
        frames = [(*sensor.render(T), T) for T in ctx]
        if min((f[1] > 0).mean() for f in frames) > 0.8:
            break
    target = (*sensor.render(tgt), tgt)
    torch.manual_seed(0)
    pred = GaussianPredictor(PredictorConfig(stride=cfg.stride, feature_dim=cfg.feature_dim))
    opt = torch.optim.Adam(pred.parameters(), lr=3e-3)
    with torch.no_grad():
        l_base, p_base = render_loss(pred, frames, target, cam, cfg, use_network=False)
    losses = []
    for _ in range(12):
        loss, _ = render_loss(pred, frames, target, cam, cfg, use_network=True)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert abs(losses[0] - l_base.item()) < 1e-4  # step 0 is the geometric base (zero head)
    assert min(losses[-3:]) < 0.97 * losses[0]
    # SSIM of an image with itself is 1, and lower for a perturbed one
    a = torch.rand(1, 3, 24, 24)
    assert abs(_ssim(a, a).item() - 1) < 1e-5 and _ssim(a, (a + 0.2 * torch.rand_like(a)).clamp(0, 1)) < 0.99

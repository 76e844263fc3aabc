"""GaussianPredictor: the untrained predictor is the geometric initialisation, and equals the network path."""
from __future__ import annotations

import numpy as np
import pytest

import torch

from iglnav_geo.gaussians.types import sh0_to_rgb  # noqa: E402
from iglnav_geo.geometry.camera import Camera  # noqa: E402
from iglnav_geo.geometry.se3 import quat_wxyz_to_rot, so3_exp  # noqa: E402
from iglnav_geo.gaussians.types import Gaussians  # noqa: E402
from iglnav_geo.networks.gaussian_predictor import GaussianPredictor, PredictorConfig  # noqa: E402


def plane_depth(cam: Camera, T: np.ndarray, n: np.ndarray, c: float) -> np.ndarray:
    """Depth image of the plane {x : n.x = c} seen from camera-to-world T (0 where it is behind)."""
    rays = cam.rays()  # (H, W, 3), z = 1
    d_world = rays @ T[:3, :3].T
    denom = d_world @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (c - n @ T[:3, 3]) / denom
    return np.where(np.isfinite(t) & (t > 0), t, 0).astype(np.float32)


def disc_axis(quat_wxyz: np.ndarray) -> np.ndarray:
    return quat_wxyz_to_rot(quat_wxyz)[:, :, 2]


@pytest.fixture
def scene(rng):
    cam = Camera(160, 120, 150.0, 150.0, 79.5, 59.5)
    T = np.eye(4)
    T[:3, :3] = so3_exp(np.array([0.2, -0.3, 0.1]))
    T[:3, 3] = [0.3, -0.2, 0.5]
    n = np.array([0.1, 0.2, 1.0])
    n /= np.linalg.norm(n)
    view = T[:3, :3] @ np.array([0.0, 0.0, 1.0])
    c = n @ (T[:3, 3] + 2.0 * view)  # the plane 2 m ahead along the optical axis
    depth = plane_depth(cam, T, n, c)
    rgb = rng.integers(0, 256, size=(120, 160, 3), dtype=np.uint8)
    return cam, T, n, c, depth, rgb


def test_untrained_is_geometric_initialisation(scene):
    cam, T, n, c, depth, rgb = scene
    cfg = PredictorConfig(stride=4, feature_dim=8)
    pred = GaussianPredictor(cfg)
    assert not pred.trained
    g = Gaussians(**pred.predict_frame(rgb, depth, cam.K, T))
    s = cfg.stride
    h, w = 120 // s, 160 // s
    assert len(g) == h * w  # the plane fills the view; no edges inside it
    # positions: the sampled pixels back-projected at their depth, on the plane
    v, u = np.mgrid[0:h, 0:w] * s + s // 2
    pc = cam.backproject(np.stack([u.ravel(), v.ravel()], 1), depth[v.ravel(), u.ravel()])
    pw = pc @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(g.means, pw, atol=1e-4)
    assert np.abs(g.means @ n - c).max() < 1e-4
    # colour: the block mean of the pixels (uint8 area filter), as SH DC
    block = rgb.reshape(h, s, w, s, 3).astype(np.float64).mean((1, 3)).reshape(-1, 3) / 255.0
    np.testing.assert_allclose(sh0_to_rgb(g.sh[:, 0]), block, atol=1 / 255 + 1e-6)
    # opacity high, scale from depth / focal, a flat disc along the surface normal
    np.testing.assert_allclose(g.opacities, cfg.opacity, atol=1e-6)
    z = depth[v.ravel(), u.ravel()]
    np.testing.assert_allclose(g.scales[:, 0], cfg.scale_mult * s * z / cam.fx, rtol=1e-4)
    np.testing.assert_allclose(g.scales[:, 1], g.scales[:, 0], rtol=1e-6)
    np.testing.assert_allclose(g.scales[:, 2], cfg.flat_ratio * g.scales[:, 0], rtol=1e-4)
    cosang = np.abs(disc_axis(g.quats) @ n)
    assert cosang.min() > np.cos(np.radians(1.0))
    # features: a soft colour histogram (non-negative, sums to one)
    assert g.features.shape == (h * w, 8)
    np.testing.assert_allclose(g.features.sum(1), 1.0, atol=1e-5)
    assert (g.features >= 0).all()


def test_network_path_with_zero_head_equals_untrained(scene):
    cam, T, n, c, depth, rgb = scene
    depth = depth.copy()
    depth[40:60, 30:90] = 0  # holes and edges too
    depth[70:90, 100:140] *= 0.7
    pred = GaussianPredictor(PredictorConfig(feature_dim=16))
    g0 = Gaussians(**pred.predict_frame(rgb, depth, cam.K, T, use_network=False))
    g1 = Gaussians(**pred.predict_frame(rgb, depth, cam.K, T, use_network=True))
    assert len(g0) == len(g1) > 0
    for name in ("means", "quats", "scales", "opacities", "sh", "features"):
        np.testing.assert_allclose(getattr(g1, name), getattr(g0, name), atol=1e-5, err_msg=name)


def test_network_residuals_are_wired_and_differentiable(scene):
    cam, T, n, c, depth, rgb = scene
    torch.manual_seed(0)
    pred = GaussianPredictor(PredictorConfig(feature_dim=4))
    torch.nn.init.normal_(pred.head.out.weight, std=0.01)
    rgb_t = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255
    d_t = torch.from_numpy(depth)[None, None]
    K = torch.from_numpy(cam.K).float()[None]
    Tt = torch.from_numpy(T).float()[None]
    base = pred(rgb_t, d_t, K, Tt, use_network=False)
    out = pred(rgb_t, d_t, K, Tt, use_network=True)
    moved = (out["means"] - base["means"]).norm(dim=-1)
    assert moved.max() > 1e-4  # residuals change the Gaussians
    loss = out["means"].square().mean() + out["sh"].square().mean() + out["opacities"].mean()
    loss.backward()
    g_enc = sum(p.grad.abs().sum() for p in pred.encoder.parameters() if p.grad is not None)
    assert g_enc > 0


def test_save_load_roundtrip(tmp_path, scene):
    cam, T, n, c, depth, rgb = scene
    torch.manual_seed(1)
    pred = GaussianPredictor(PredictorConfig(feature_dim=4, stride=8))
    torch.nn.init.normal_(pred.head.out.weight, std=0.01)
    pred.save(tmp_path / "w.pt", meta={"note": "test"})
    back = GaussianPredictor.load(tmp_path / "w.pt")
    assert back.trained and back.config.stride == 8 and back.config.feature_dim == 4
    a = Gaussians(**pred.predict_frame(rgb, depth, cam.K, T, use_network=True))
    b = Gaussians(**back.predict_frame(rgb, depth, cam.K, T))
    np.testing.assert_allclose(a.means, b.means, atol=1e-6)

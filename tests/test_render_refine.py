"""Pose refinement options: the "icp" depth pre-alignment stage and the view culling, on a synthetic
room corner whose ground truth is known."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from iglnav_geo.geometry import se3


APEX = np.array([0.0, 0.0, 3.2])
FACES = ([0.6, 0.0, 0.8], [-0.3, 0.52, 0.8], [-0.3, -0.52, 0.8])


def _exact_depth(cam, T):
    """The scene's true depth at camera pose ``T`` by ray casting the faces and the box front (the renderer's
    expected depth of overlapping discs is biased towards the camera on tilted faces: not a ground truth)."""
    R, o = T[:3, :3], T[:3, 3]
    rays = cam.rays()                                   # (H, W, 3), z = 1: the ray parameter is the depth
    d = rays @ R.T
    best = np.full(rays.shape[:2], np.inf)
    planes = [(np.asarray(n) / np.linalg.norm(n), APEX) for n in FACES] + [(np.array([0.0, 0.0, 1.0]),
                                                                              np.array([0.5, -0.4, 2.2]))]
    for k, (n, p0) in enumerate(planes):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((p0 - o) @ n) / (d @ n)
        x = o + t[..., None] * d
        if k < 3:
            ok = (x[..., 2] > 1.2) & (x[..., 2] <= 3.2 + 1e-9) & (np.abs(x[..., :2]) < 2.0).all(-1)
        else:
            ok = (np.abs(x[..., 0] - 0.5) < 0.25) & (np.abs(x[..., 1] + 0.4) < 0.25)
        ok &= t > 0
        best = np.where(ok & (t < best), t, best)
    return np.where(np.isfinite(best), best, 0.0)


def _corner_scene(rng, spacing=0.03):
    """A textured three-faced hollow (normals tilted 37 deg off the view axis, the camera at T=I looking down +z
    into it: x right, y down) and a box inside: all 6 degrees of freedom are constrained by the geometry, and no
    face is seen at a grazing angle (the expected depth of discs seen edge-on is biased towards the camera)."""
    from iglnav_geo.gaussians.types import Gaussians

    a = np.arange(-2.5, 2.5, spacing)
    u, v = [x.ravel() for x in np.meshgrid(a, a)]
    pts, nrm = [], []
    for n in FACES:
        n = np.asarray(n) / np.linalg.norm(n)
        t1 = np.cross(n, [0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(n, t1)
        p = APEX + u[:, None] * t1 + v[:, None] * t2
        keep = (p[:, 2] > 1.2) & (p[:, 2] < 3.2) & (np.abs(p[:, :2]) < 2.0).all(1)
        pts.append(p[keep]); nrm.append(np.repeat(n[None], keep.sum(), 0))
    b = np.arange(-0.25, 0.25, spacing)
    bu, bv = [x.ravel() for x in np.meshgrid(b, b)]
    pts.append(np.stack([bu + 0.5, bv - 0.4, np.full_like(bu, 2.2)], 1))
    nrm.append(np.tile([0.0, 0.0, 1.0], (len(bu), 1)))
    n = np.concatenate(nrm)
    p = np.concatenate(pts)
    q = se3.quat_wxyz_from_z_axis(n)                             # the discs' local z along n
    r = np.full(len(p), 0.6 * spacing)
    rgb = rng.uniform(0.1, 0.9, size=(len(p), 3))
    return Gaussians.from_rgb(p.astype(np.float32), q.astype(np.float32),
                              np.stack([r, r, 0.1 * r], 1).astype(np.float32), np.full(len(p), 0.95, np.float32),
                              rgb.astype(np.float32)).to_torch()


def _render(g, cam, T):
    from iglnav_geo.render import rasterize

    with torch.no_grad():
        rgb, depth, alpha, _ = rasterize(g, cam, torch.as_tensor(T, dtype=torch.float32))
    return (rgb.clamp(0, 1).numpy() * 255).astype(np.uint8), _exact_depth(cam, np.asarray(T, dtype=np.float64))


def test_icp_stage_recovers_pose_from_10cm_5deg(rng):
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.render.refine import RefineConfig, pose_refine_photometric

    g = _corner_scene(rng)
    cam = Camera.from_hfov(96, 72, np.deg2rad(70))
    T_true = se3.se3_exp(np.array([0.05, -0.03, 0.1, 0.02, -0.03, 0.01]))
    rgb, depth = _render(g, cam, T_true)
    assert (depth > 0).mean() > 0.8
    cfg = RefineConfig(stages=(("icp", 1.0, 30, 0.15),))
    for k in range(3):
        xi = rng.normal(size=6)
        xi[:3] *= 0.10 / np.linalg.norm(xi[:3])
        xi[3:] *= np.deg2rad(5.0) / np.linalg.norm(xi[3:])
        T0 = T_true @ se3.se3_exp(xi)
        T, info = pose_refine_photometric(g, cam, T0, rgb, depth, config=cfg)
        dt, dr = se3.pose_error(T, T_true)
        assert dt < 3e-3 and np.degrees(dr) < 0.15, (k, dt, np.degrees(dr))
        assert info["evaluations"] >= 1                      # the ICP passes are recorded (inlier RMSE)


def test_icp_stage_skipped_without_depth_and_replaces_later_stages(rng):
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.render.refine import RefineConfig, pose_refine_photometric

    g = _corner_scene(rng, spacing=0.05)
    cam = Camera.from_hfov(48, 36, np.deg2rad(70))
    T_true = np.eye(4)
    rgb, depth = _render(g, cam, T_true)
    T0 = se3.se3_exp(np.array([0.03, 0.0, 0.0, 0.0, 0.02, 0.0]))
    # no depth: the icp stage leaves the pose alone, the 2 Adam steps run (2 loss evaluations)
    cfg = RefineConfig(stages=(("icp", 1.0, 30, 0.15), ("adam", 1.0, 2, 0.3)))
    T, info = pose_refine_photometric(g, cam, T0, rgb, None, config=cfg)
    assert info["evaluations"] == 2
    # with depth: the icp stage registers it, the Adam stage is skipped (only the ICP passes are recorded) ...
    cfg = RefineConfig(stages=cfg.stages + (("gn", 1.0, 2, 0.05),))
    T, info = pose_refine_photometric(g, cam, T0, rgb, depth, config=cfg)
    assert 1 <= info["evaluations"] <= 2
    assert se3.pose_error(T, T_true)[0] < se3.pose_error(T0, T_true)[0]
    # ... and the GN polish runs only when asked for (Adam still skipped: at most 2 GN evaluations more)
    cfg2 = RefineConfig(stages=cfg.stages, photometric_after_icp=True)
    T, info2 = pose_refine_photometric(g, cam, T0, rgb, depth, config=cfg2)
    assert info["evaluations"] + 1 <= info2["evaluations"] <= info["evaluations"] + 2


def test_culling_does_not_change_the_render_objective(rng):
    """The view culling drops only Gaussians the pose's neighbourhood cannot see: a GN step with and without it
    lands on the same pose."""
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.render.refine import RefineConfig, cull_to_view, pose_refine_photometric

    g = _corner_scene(rng, spacing=0.05)
    cam = Camera.from_hfov(48, 36, np.deg2rad(60))
    T_true = se3.se3_exp(np.array([0.0, 0.0, 0.0, 0.0, 0.6, 0.0]))  # turned 34 deg: part of the map is behind
    gc = cull_to_view(g, cam, T_true, 0.3)
    assert 0 < len(gc) < len(g)
    rgb, depth = _render(g, cam, T_true)
    T0 = T_true @ se3.se3_exp(np.array([0.01, 0.0, -0.01, 0.0, 0.01, 0.0]))
    res = []
    for margin in (0.3, None):
        cfg = RefineConfig(stages=(("gn", 1.0, 2, 0.05),), cull_margin=margin)
        res.append(pose_refine_photometric(g, cam, T0, rgb, depth, config=cfg)[0])
    np.testing.assert_allclose(res[0], res[1], atol=1e-5)


def test_bad_stage_method_is_a_config_error():
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.render.refine import RefineConfig, pose_refine_photometric

    g = _corner_scene(np.random.default_rng(0), spacing=0.1)
    cam = Camera.from_hfov(16, 12, 1.0)
    with pytest.raises(ConfigError):
        pose_refine_photometric(g, cam, np.eye(4), np.zeros((12, 16, 3), np.uint8),
                                config=RefineConfig(stages=(("sgd", 1.0, 2, 0.1),)))

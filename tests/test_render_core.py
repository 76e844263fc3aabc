"""Renderer: the numba fast path held to the pure-torch reference, pose Jacobian against finite differences,
and synthetic scenes with known ground truth (a single Gaussian, a wall at a known depth, pose recovery)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from iglnav_geo.errors import ConfigError, PoseError
from iglnav_geo.gaussians.types import Gaussians
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.render import RefineConfig, pose_refine_photometric, rasterize
from iglnav_geo.geometry.se3_torch import se3_exp
from iglnav_geo.render.project import bin_tiles_numpy, tile_rects


def random_scene(rng, n=400, sh_degree=3, dtype=torch.float32):
    means = rng.uniform([-1.2, -0.9, 1.5], [1.2, 0.9, 4.0], (n, 3))
    quats = rng.normal(size=(n, 4))
    scales = rng.uniform(0.02, 0.2, (n, 3))
    opac = rng.uniform(0.2, 0.98, n)
    k = (sh_degree + 1) ** 2
    sh = rng.normal(0, 0.4, (n, k, 3))
    sh[:, 0] = rng.normal(0, 1.0, (n, 3))
    g = Gaussians(means, quats, scales, opac, sh).to_torch(dtype=dtype)
    for f in ("means", "quats", "scales", "opacities", "sh"):
        getattr(g, f).requires_grad_(True)
    return g


def pose_looking_at(eye, target):
    from iglnav_geo.geometry.se3 import look_at

    return look_at(eye, target, up=(0.0, 1e-3, 1.0))


CAM = Camera(75, 53, 61.0, 66.0, 40.3, 24.7)  # odd size, partial tiles, off-centre principal point


def _render_loss(g, cam, T, backend, xi, weights, frozen=None, depth_mode="surface"):
    rgb, depth, alpha, meta = rasterize(g, cam, T, backend=backend, pose_delta=xi, background=[0.2, 0.3, 0.1],
                                        frozen=frozen, depth_mode=depth_mode)
    wr, wd, wa = weights
    loss = (rgb * wr).sum() + (depth * wd).sum() + (alpha * wa).sum()
    return loss, (rgb, depth, alpha, meta)


@pytest.mark.parametrize("sh_degree,depth_mode", [(0, "surface"), (3, "surface"), (0, "centre")])
def test_fast_path_matches_reference(rng, sh_degree, depth_mode):
    g = random_scene(rng, sh_degree=sh_degree)
    T = torch.as_tensor(pose_looking_at(np.array([0.3, -0.2, -0.4]), [0, 0, 2.5]), dtype=torch.float32)
    H, W = CAM.height, CAM.width
    weights = (torch.as_tensor(rng.uniform(-1, 1, (H, W, 3)), dtype=torch.float32),
               torch.as_tensor(rng.uniform(-1, 1, (H, W)), dtype=torch.float32),
               torch.as_tensor(rng.uniform(-1, 1, (H, W)), dtype=torch.float32))
    params = [g.means, g.quats, g.scales, g.opacities, g.sh]
    res = {}
    for be in ("torch", "numba"):
        xi = torch.zeros(6, requires_grad=True)
        loss, out = _render_loss(g, CAM, T, be, xi, weights, depth_mode=depth_mode)
        grads = torch.autograd.grad(loss, [xi] + params)
        res[be] = (out, grads)
    (ro, rg), (fo, fg) = res["torch"], res["numba"]
    assert fo[3]["backend"] == "numba" and ro[3]["backend"] == "torch"
    assert fo[3]["n_visible"] == ro[3]["n_visible"] > 100
    assert (ro[2] > 0.5).float().mean() > 0.3  # the scene covers a good part of the image
    for a, b in zip(ro[:3], fo[:3]):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-4)
    for name, a, b in zip(["pose", "means", "quats", "scales", "opacities", "sh"], rg, fg):
        rel = float((a - b).norm() / a.norm())
        assert rel < 0.01, f"gradient of {name}: relative difference {rel:.3g}"
        assert a.norm() > 0
        torch.testing.assert_close(b, a, rtol=0.01, atol=0.01 * float(a.abs().max()))


def test_feature_channels_and_float64_inputs(rng):
    """Any channel count through ``colors`` (features), float64 Gaussians on the numba path: same as reference."""
    g = random_scene(rng, n=150, sh_degree=0, dtype=torch.float64)
    feats = torch.tensor(rng.normal(size=(150, 5)), requires_grad=True)
    T = torch.as_tensor(pose_looking_at(np.array([0.0, 0.1, -0.2]), [0, 0, 2.5]))
    out = {}
    for be in ("torch", "numba"):
        f, d, a, _ = rasterize(g, CAM, T, backend=be, colors=feats)
        assert f.shape == (CAM.height, CAM.width, 5)
        (gf, gm) = torch.autograd.grad((f * f).sum() + d.sum(), [feats, g.means])
        out[be] = (f.detach(), gf, gm)
    for a, b in zip(out["torch"], out["numba"]):
        torch.testing.assert_close(b, a, rtol=1e-3, atol=1e-3 * float(a.abs().max()))


def test_binning_numba_equals_numpy(rng):
    from iglnav_geo.render.composite_kernels import bin_tiles

    m = 3000
    means2d = rng.uniform(-20, 340, (m, 2)).astype(np.float32)
    radii = rng.integers(1, 40, m).astype(np.int32)
    depths = rng.choice(np.linspace(0.5, 5, 50), m).astype(np.float32)  # ties: both must keep input order
    rects = tile_rects(means2d, radii, 330, 250)
    o1, f1 = bin_tiles(rects, depths, 21, 16)
    o2, f2 = bin_tiles_numpy(rects, depths, 21, 16)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(f1, f2)
    for t in rng.integers(0, 21 * 16, 20):  # lists are depth sorted
        d = depths[f1[o1[t]:o1[t + 1]]]
        assert np.all(np.diff(d) >= 0)


def test_pose_jacobian_matches_finite_differences(rng):
    """Analytic pose gradient (numba and reference) vs central differences of the float64 reference, with the
    visible set and depth order frozen at the linearisation point. The step is tiny because the 1/255 alpha
    floor, the 0.999 clamp and the 1e-4 transmittance stop make the image piecewise smooth: a larger step crosses
    some pixel's threshold (float64 keeps the quotient accurate)."""
    g64 = random_scene(rng, n=250, sh_degree=1, dtype=torch.float64)
    T = torch.as_tensor(pose_looking_at(np.array([0.1, 0.2, -0.3]), [0, 0, 2.5]), dtype=torch.float64)
    H, W = CAM.height, CAM.width
    weights = tuple(torch.as_tensor(rng.uniform(0, 1, s), dtype=torch.float64) for s in ((H, W, 3), (H, W), (H, W)))
    xi0 = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    loss, out = _render_loss(g64, CAM, T, "torch", xi0, weights)
    frozen = out[3]
    (g_ref,) = torch.autograd.grad(loss, [xi0])
    g32 = Gaussians(*(getattr(g64, f).detach().float() for f in ("means", "quats", "scales", "opacities", "sh")))
    xi1 = torch.zeros(6, requires_grad=True)
    loss32, _ = _render_loss(g32, CAM, T.float(), "numba", xi1, tuple(w.float() for w in weights))
    (g_fast,) = torch.autograd.grad(loss32, [xi1])
    eps = 1e-7
    fd = np.zeros(6)
    with torch.no_grad():
        for k in range(6):
            e = torch.zeros(6, dtype=torch.float64)
            e[k] = eps
            lp, _ = _render_loss(g64, CAM, T, "torch", e, weights, frozen=frozen)
            lm, _ = _render_loss(g64, CAM, T, "torch", -e, weights, frozen=frozen)
            fd[k] = float(lp - lm) / (2 * eps)
    scale = np.abs(fd).max()
    assert scale > 1.0
    np.testing.assert_allclose(g_ref.numpy(), fd, rtol=1e-4, atol=1e-4 * scale)
    np.testing.assert_allclose(g_fast.double().numpy(), fd, rtol=0.01, atol=0.01 * scale)


def test_surface_depth_slope_cap_gradients(rng):
    """Flat Gaussians in random orientations (some near edge-on, where the surface-depth slope is capped): the
    numba gradients match the reference's, and the reference's pose gradient matches finite differences."""
    from iglnav_geo.render.project import project_gaussians

    g64 = random_scene(rng, n=250, sh_degree=0, dtype=torch.float64)
    with torch.no_grad():
        g64.scales[:, 2] = 1e-3
    T = torch.as_tensor(pose_looking_at(np.array([0.1, 0.2, -0.3]), [0, 0, 2.5]), dtype=torch.float64)
    with torch.no_grad():   # capped slopes change the depth by exactly the largest scale across 1 sigma
        pr = project_gaussians(g64.means, g64.quats, g64.scales, CAM, T, opacities=g64.opacities)
        A, B, C = pr.conics.unbind(-1)
        det = A * C - B * B
        sx, sy = pr.depth_slopes.unbind(-1)
        D = torch.sqrt((C * sx * sx - 2 * B * sx * sy + A * sy * sy) / det)
        capped = int((D > 0.999 * g64.scales[pr.ids].abs().amax(1)).sum())
    assert capped >= 10, capped
    H, W = CAM.height, CAM.width
    wd = torch.as_tensor(rng.uniform(0, 1, (H, W)), dtype=torch.float64)
    weights = (torch.zeros(H, W, 3, dtype=torch.float64), wd, torch.zeros(H, W, dtype=torch.float64))
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    params = [g64.means, g64.quats, g64.scales]
    loss, out = _render_loss(g64, CAM, T, "torch", xi, weights)
    g_ref = torch.autograd.grad(loss, [xi] + params)
    g32 = Gaussians(*(getattr(g64, f).detach().float().requires_grad_(True)
                      for f in ("means", "quats", "scales", "opacities", "sh")))
    xi32 = torch.zeros(6, requires_grad=True)
    loss32, _ = _render_loss(g32, CAM, T.float(), "numba", xi32, tuple(w.float() for w in weights))
    g_fast = torch.autograd.grad(loss32, [xi32, g32.means, g32.quats, g32.scales])
    for name, a, b in zip(["pose", "means", "quats", "scales"], g_ref, g_fast):
        rel = float((a - b.double()).norm() / a.norm())
        assert rel < 0.01, f"gradient of {name}: relative difference {rel:.3g}"
    eps, fd = 1e-7, np.zeros(6)
    with torch.no_grad():
        for k in range(6):
            e = torch.zeros(6, dtype=torch.float64)
            e[k] = eps
            lp, _ = _render_loss(g64, CAM, T, "torch", e, weights, frozen=out[3])
            lm, _ = _render_loss(g64, CAM, T, "torch", -e, weights, frozen=out[3])
            fd[k] = float(lp - lm) / (2 * eps)
    np.testing.assert_allclose(g_ref[0].numpy(), fd, rtol=1e-4, atol=1e-4 * np.abs(fd).max())


def test_se3_exp_torch_matches_numpy(rng):
    for xi in [rng.normal(0, 0.5, 6), np.r_[rng.normal(0, 1, 3), 1e-9 * rng.normal(size=3)], np.zeros(6)]:
        np.testing.assert_allclose(se3_exp(torch.as_tensor(xi)).numpy(), se3.se3_exp(xi), atol=1e-12)
    # smooth at zero: the gradient there is finite
    x = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    se3_exp(x).sum().backward()
    assert torch.isfinite(x.grad).all()


def test_single_gaussian_known_image():
    """One isotropic Gaussian: the peak alpha is its opacity, at its projection; depth is its z; colour its DC."""
    cam = Camera(64, 48, 50.0, 50.0, 31.0, 22.0)
    s = 0.05
    p_cam = np.array([0.2, -0.1, 2.0])
    T = pose_looking_at(np.array([0.0, 0.0, 0.0]), [0, 0, 1])
    mean = se3.transform_points(T, p_cam[None])
    g = Gaussians.from_rgb(mean, np.array([[1.0, 0, 0, 0]]), np.full((1, 3), s), np.array([0.7]),
                           np.array([[0.9, 0.4, 0.1]]))
    for be in ("numba", "torch"):
        rgb, depth, alpha, meta = rasterize(g, cam, torch.as_tensor(T, dtype=torch.float32), backend=be)
        uv = cam.project(p_cam[None])[0][0]
        assert np.allclose(uv, [36.0, 19.5])
        a = alpha.numpy()
        # EWA: the 2D covariance is s^2 J J^T + 0.3 I (low-pass dilation), J the perspective Jacobian at the mean
        x, y, z = p_cam
        J = np.array([[50.0 / z, 0, -50.0 * x / z**2], [0, 50.0 / z, -50.0 * y / z**2]])
        Q = np.linalg.inv(s**2 * J @ J.T + 0.3 * np.eye(2))
        v, u = np.mgrid[0:48, 0:64]
        d = np.stack([u - uv[0], v - uv[1]], -1)
        expect = 0.7 * np.exp(-0.5 * np.einsum("hwi,ij,hwj->hw", d, Q, d))
        expect[expect < 1 / 255] = 0
        np.testing.assert_allclose(a, expect, atol=2e-3)
        # surface depth: the ray's point of maximum density; isotropic, that is the foot of the perpendicular
        # from the centre, linearised at the centre: dz/dx = -z^2 p_x / |p|^2 (x = (u - cx) / fx)
        n2 = float(p_cam @ p_cam)
        expect_d = 2.0 - 4.0 * x / n2 * (u - uv[0]) / 50.0 - 4.0 * y / n2 * (v - uv[1]) / 50.0
        np.testing.assert_allclose(depth.numpy()[a > 0], expect_d[a > 0], atol=1e-4)
        np.testing.assert_allclose(rgb.numpy()[a > 0] / a[a > 0, None], np.broadcast_to([0.9, 0.4, 0.1],
                                   (int((a > 0).sum()), 3)), atol=1e-3)
        _, depth_c, _, _ = rasterize(g, cam, torch.as_tensor(T, dtype=torch.float32), backend=be, depth_mode="centre")
        np.testing.assert_allclose(depth_c.numpy()[a > 0], 2.0, atol=1e-4)   # classic 3DGS: the centre's z


def wall_scene(rng, n_side=60, depth=3.0, size=3.0):
    xs = np.linspace(-size / 2, size / 2, n_side)
    X, Y = np.meshgrid(xs, xs)
    means = np.stack([X.ravel(), Y.ravel(), np.full(X.size, depth)], 1)
    step = size / (n_side - 1)
    scales = np.tile([step * 0.8, step * 0.8, 0.002], (X.size, 1))
    rgb = rng.uniform(0, 1, (X.size, 3))
    return Gaussians.from_rgb(means, np.tile([1.0, 0, 0, 0], (X.size, 1)), scales, np.full(X.size, 0.95), rgb)


def test_wall_depth_and_alpha(rng):
    g = wall_scene(rng)
    cam = Camera.from_hfov(80, 60, np.deg2rad(50))
    rgb, depth, alpha, meta = rasterize(g, cam, torch.eye(4))
    a, d = alpha.numpy(), depth.numpy()
    assert a.min() > 0.99
    np.testing.assert_allclose(d, 3.0, atol=1e-3)
    np.testing.assert_allclose(meta["depth_sum"].numpy(), 3.0 * a, atol=1e-3)
    # a wall behind is hidden: adding it leaves the image unchanged to the transmittance floor
    from iglnav_geo.gaussians.types import concat

    g2 = wall_scene(rng, depth=5.0)
    rgb2, depth2, _, _ = rasterize(concat([g, g2]), cam, torch.eye(4))
    np.testing.assert_allclose(depth2.numpy(), d, atol=0.02)
    np.testing.assert_allclose(rgb2.numpy(), rgb.numpy(), atol=0.02)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_slanted_wall_renders_its_true_depth(rng, backend):
    """Surfels (flat Gaussians) on a plane tilted 60 deg from the view direction: "surface" depth is the plane's
    depth at every pixel (ray-plane intersection); "centre" depth (classic 3DGS) comes out too near, because at each
    pixel the disc nearest the camera wins the compositing."""
    n_side, size = 80, 4.0
    xs = np.linspace(-size / 2, size / 2, n_side)
    X, Y = np.meshgrid(xs, xs)
    step = size / (n_side - 1)
    R = se3.so3_exp(np.array([0.0, np.deg2rad(60.0), 0.0]))   # local z (the normal) tilted 60 deg about y
    local = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    centre = np.array([0.0, 0.0, 3.0])
    means = local @ R.T + centre
    w = np.cos(np.deg2rad(30.0))   # quaternion of R (rotation about y by 60 deg)
    quat = np.tile([w, 0.0, np.sin(np.deg2rad(30.0)), 0.0], (X.size, 1))
    scales = np.tile([step * 0.8, step * 0.8, 0.002], (X.size, 1))
    g = Gaussians.from_rgb(means, quat, scales, np.full(X.size, 0.95), rng.uniform(0, 1, (X.size, 3)))
    cam = Camera.from_hfov(80, 60, np.deg2rad(40))
    n = R[:, 2]
    v, u = np.mgrid[0:cam.height, 0:cam.width]
    rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u, dtype=float)], -1)
    true_z = (n @ centre) / (rays @ n)                     # ray-plane intersection, camera z
    # away from grazing (incidence < 65 deg: the far side here is seen at up to 80 deg, where the linearised
    # depth across a 12 cm disc is off by centimetres)
    ok = np.abs(rays @ n) / np.linalg.norm(rays, axis=-1) > np.cos(np.deg2rad(65))
    errs = {}
    for mode in ("surface", "centre"):
        _, depth, alpha, _ = rasterize(g, cam, torch.eye(4), backend=backend, depth_mode=mode)
        m = (alpha.numpy() > 0.99) & ok
        assert m.mean() > 0.5
        errs[mode] = depth.numpy()[m] - true_z[m]
    # measured (3-8 m away): surface median -1.3 mm (the linearisation of a convex depth), 95th percentile 8.8 mm;
    # centre median -42 mm
    assert abs(np.median(errs["surface"])) < 2.5e-3 and np.percentile(np.abs(errs["surface"]), 95) < 0.015
    assert np.median(errs["centre"]) < -0.02


def test_pose_refine_recovers_synthetic_pose(rng):
    """Render a textured room at a known pose, start 5 cm / 3 deg off, recover it."""
    from iglnav_geo.pipelines.bench_render import corner_pose, room_scene

    g = room_scene(40_000, seed=1)
    cam = Camera.from_hfov(160, 120, np.deg2rad(80))
    T_true = corner_pose()
    with torch.no_grad():
        rgb, depth, alpha, _ = rasterize(g, cam, torch.as_tensor(T_true, dtype=torch.float32))
    xi = np.r_[rng.normal(size=3), rng.normal(size=3)]
    xi[:3] *= 0.05 / np.linalg.norm(xi[:3])
    xi[3:] *= np.deg2rad(3) / np.linalg.norm(xi[3:])
    T0 = T_true @ se3.se3_exp(xi)
    T, info = pose_refine_photometric(g, cam, T0, rgb.numpy(), depth.numpy(),
                                      config=RefineConfig(stages=(("adam", 1.0, 40, 0.3), ("gn", 1.0, 4, 0.02))))
    dt, dr = se3.pose_error(T, T_true)
    assert dt < 0.005 and np.degrees(dr) < 0.2, (dt, np.degrees(dr))
    assert info["loss"][-1] < 0.2 * info["loss"][0]


def test_bad_inputs_raise_project_errors(rng):
    g = random_scene(rng, n=10, sh_degree=0)
    with pytest.raises(ConfigError):
        rasterize(g, CAM, torch.eye(4), backend="vulkan")
    with pytest.raises(PoseError):
        rasterize(g, CAM, torch.full((4, 4), float("nan")))
    with pytest.raises(PoseError):
        rasterize(g, CAM, torch.eye(3))


def test_empty_and_out_of_view(rng):
    g = random_scene(rng, n=20, sh_degree=0)
    T = torch.as_tensor(pose_looking_at(np.array([0.0, 0, 0]), [0, 0, -1]), dtype=torch.float32)  # looking away
    for be in ("numba", "torch"):
        rgb, depth, alpha, meta = rasterize(g, CAM, T, backend=be, background=[0.5, 0.5, 0.5])
        assert meta["n_visible"] == 0
        assert float(alpha.detach().abs().max()) == 0.0 and float(depth.detach().abs().max()) == 0.0
        np.testing.assert_allclose(rgb.detach().numpy(), 0.5)

"""Fine goal localization: the GTSAM point-pair factor's Jacobians, the lifting, and pose recovery on
synthetic renders with known poses (with and without goal depth, with unknown intrinsics), failure as an answer."""
from __future__ import annotations

import math

import numpy as np
import pytest

from _synthetic_room import corner_room, looking_into, render_goal


@pytest.fixture(scope="module")
def room():
    from iglnav_geo.geometry.camera import Camera

    g = corner_room(0)
    cam = Camera.from_hfov(320, 240, math.radians(70))
    T = looking_into()
    rgb, depth = render_goal(g, cam, T)
    return g, cam, T, rgb, depth


def _perturbations(n, t_m, r_deg, seed):
    from iglnav_geo.geometry import se3

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        xi = rng.normal(size=6)
        xi[:3] *= t_m / np.linalg.norm(xi[:3])
        xi[3:] *= math.radians(r_deg) / np.linalg.norm(xi[3:])
        out.append(se3.se3_exp(xi))
    return out


def test_point_pair_factor_jacobians_match_finite_differences():
    import gtsam

    from iglnav_geo.localize.fine import point_pair_factor

    rng = np.random.default_rng(3)
    for _ in range(5):
        X = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
        V = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
        p, q = rng.normal(size=3) + [0, 0, 2], rng.normal(size=3) + [0, 0, 2]
        kx, kv = gtsam.symbol("x", 0), gtsam.symbol("v", 0)
        f = point_pair_factor(kx, kv, p, q, gtsam.noiseModel.Unit.Create(3))
        vals = gtsam.Values()
        vals.insert(kx, X)
        vals.insert(kv, V)
        lin = f.linearize(vals)
        A, b = lin.jacobian()
        assert A.shape == (3, 12)
        e0 = f.unwhitenedError(vals)
        np.testing.assert_allclose(b, -e0, atol=1e-12)
        h = 1e-6
        num = np.zeros((3, 12))
        for j, (key, pose) in enumerate(((kx, X), (kv, V))):
            for k in range(6):
                d = np.zeros(6)
                d[k] = h
                vp, vm = gtsam.Values(vals), gtsam.Values(vals)
                vp.update(key, pose.retract(d))
                vm.update(key, pose.retract(-d))
                num[:, 6 * j + k] = (f.unwhitenedError(vp) - f.unwhitenedError(vm)) / (2 * h)
        np.testing.assert_allclose(A, num, atol=1e-6)


def test_pose_graph_recovers_a_known_pose_from_noisy_pairs_with_outliers():
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.fine import pair_covariance, solve_pose_graph, viewpoints_around

    rng = np.random.default_rng(0)
    T_true = se3.make_pose(se3.so3_exp([0.1, -0.2, 0.3]), [1.0, 2.0, 0.5])
    views = viewpoints_around(T_true @ se3.se3_exp([0.05, 0, 0, 0, 0.02, 0]), 3, 0.15, 2.0)
    pairs, covs = [], []
    for i in range(300):
        p = np.array([rng.uniform(-1, 1), rng.uniform(-0.8, 0.8), rng.uniform(1, 3)])
        w = T_true[:3, :3] @ p + T_true[:3, 3]
        k = i % 3
        V = views[k]
        q = V[:3, :3].T @ (w - V[:3, 3])
        if i % 10 == 0:
            q = q + rng.normal(size=3) * 0.3     # 10% gross outliers
        else:
            q = q + rng.normal(size=3) * 0.002
        pairs.append((k, p, q))
        covs.append(pair_covariance(p, 1.5, 500.0, 0.02))
    T0 = T_true @ se3.se3_exp([0.1, -0.05, 0.08, 0.05, 0.03, -0.04])
    T, r = solve_pose_graph(T0, views, pairs, covs, "cauchy", 2.0)
    dt, dr = se3.pose_error(T, T_true)
    assert dt < 0.002 and math.degrees(dr) < 0.1, (dt, math.degrees(dr))
    assert np.median(r[::10]) > 5 * np.median(r[1::10])   # the outliers stand out after the solve


def test_sample_depth_rejects_edges_and_invalid_pixels():
    from iglnav_geo.localize.fine import sample_depth

    d = np.full((10, 10), 2.0, np.float32)
    d[:, 5:] = 3.0
    d[8, 1] = 0.0
    z = sample_depth(d, np.array([[2.0, 2.0], [4.6, 3.0], [7.2, 3.1], [1.0, 7.0], [0.0, 0.0], [20.0, 3.0]]), 0.05)
    np.testing.assert_allclose(z, [2.0, 0.0, 3.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("with_depth", [True, False])
def test_fine_recovers_synthetic_render_pose(room, with_depth):
    """Goal = a render of the synthetic corner at a known pose; start 30 cm / 10 deg away: recovered within
    5 mm / 0.2 deg (measured: 0.8-2 mm, 0.04-0.07 deg), and better than the no-re-rendering baseline's start."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.fine import FineConfig, FineLocalizer
    from iglnav_geo.localize.types import GoalImage

    g, cam, T, rgb, depth = room
    loc = FineLocalizer(g, FineConfig(matcher="orb"))
    for dT in _perturbations(1, 0.3, 10.0, seed=1 + with_depth):
        res = loc.localize(GoalImage(rgb, depth if with_depth else None, cam), T @ dT)
        dt, dr = se3.pose_error(res.T_world_cam, T)
        assert res.status == "localized", res.reason
        assert dt < 0.005 and math.degrees(dr) < 0.2, (dt, math.degrees(dr))
        assert 0.5 < res.confidence <= 1.0
        it0 = res.iterations[0]
        assert it0.mode == ("3d-3d" if with_depth else "2d-3d") and it0.matches >= it0.verified > 0
        assert res.info["baseline"]["status"] == "localized"


def test_fine_unknown_intrinsics_refines_the_focal(room):
    """No camera, a 60 deg hint for a 70 deg photo: the focal is refined (to within 1%) and the pose recovered."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.fine import FineLocalizer
    from iglnav_geo.localize.types import GoalImage

    g, cam, T, rgb, depth = room
    (dT,) = _perturbations(1, 0.1, 4.0, seed=7)
    res = FineLocalizer(g).localize(GoalImage(rgb, depth, None, math.radians(60.0)), T @ dT)
    assert res.status == "localized", res.reason
    assert abs(res.info["camera"]["fx"] - cam.fx) < 0.01 * cam.fx
    dt, dr = se3.pose_error(res.T_world_cam, T)
    assert dt < 0.01 and math.degrees(dr) < 0.3, (dt, math.degrees(dr))
    assert any(it.focal_px for it in res.iterations) and res.iterations[-1].mode == "3d-3d"


def test_fine_says_not_localized_on_a_view_the_map_does_not_hold(room):
    """The goal photo is of another room (other texture): too few consistent matches, confidence 0."""
    from iglnav_geo.localize.fine import FineLocalizer
    from iglnav_geo.localize.types import GoalImage

    g, cam, T, _, _ = room
    other = corner_room(5)
    rgb, depth = render_goal(other, cam, T)
    res = FineLocalizer(g).localize(GoalImage(rgb, depth, cam), T)
    assert res.status == "not_localized" and res.confidence == 0.0
    assert "too few" in res.reason


def test_fine_rejects_bad_inputs(room):
    from iglnav_geo.errors import ConfigError, DataError, PoseError
    from iglnav_geo.localize.fine import FineConfig, FineLocalizer
    from iglnav_geo.localize.types import GoalImage

    g, cam, T, rgb, depth = room
    loc = FineLocalizer(g)
    with pytest.raises(DataError):
        loc.localize(GoalImage(rgb, depth[:-1], cam), T)
    bad = T.copy()
    bad[:3, :3] *= 2.0
    with pytest.raises(PoseError):
        loc.localize(GoalImage(rgb, depth, cam), bad)
    with pytest.raises(ConfigError):
        FineConfig(matcher="loftr").validate()


@pytest.mark.slow
def test_photometric_polish_is_kept_only_when_it_lowers_the_error(room):
    """Without goal depth the photometric polish lowers the match error on the exact synthetic render and is kept
    (measured: 0.6 mm -> 0.02 mm); with depth its ICP stage moved the pose 5 mm and raised the error: rejected."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.fine import FineConfig, FineLocalizer
    from iglnav_geo.localize.types import GoalImage

    g, cam, T, rgb, depth = room
    (dT,) = _perturbations(1, 0.12, 4.0, seed=11)
    for d in (None, depth):
        res = FineLocalizer(g, FineConfig(polish=True)).localize(GoalImage(rgb, d, cam), T @ dT)
        p = res.info["polish"]
        assert p["kept"] == (p["error_after"] < p["error_before"])
        assert se3.pose_error(res.T_world_cam, T)[0] < 0.005


# ---------------------------------------------------------------------------------------------- dense stage
def _plane_discs(z_layers, size=1.2, spacing=0.01, seed=0):
    """Opaque flat discs (normal +z) on fronto-parallel planes z = each of ``z_layers`` over [-size/2, size/2]^2."""
    from iglnav_geo.gaussians.types import Gaussians

    rng = np.random.default_rng(seed)
    g = np.arange(-size / 2, size / 2, spacing)
    xx, yy = np.meshgrid(g, g)
    pts = [np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, z)], 1) for z in z_layers]
    m = np.concatenate(pts).astype(np.float32)
    n = len(m)
    quats = np.tile(np.array([1.0, 0, 0, 0], np.float32), (n, 1))          # local z = world z: the disc normal
    scales = np.tile(np.array([spacing, spacing, 0.0005], np.float32), (n, 1))
    sh = (rng.random((n, 1, 3)).astype(np.float32) - 0.5)
    return Gaussians(means=m, quats=quats, scales=scales, opacities=np.full(n, 0.95, np.float32), sh=sh)


def test_render_depth_bias_measures_the_nearest_layer_offset():
    """Two opaque disc layers 2 cm apart, seen head-on: the render shows the near one (2.00 m), the disc centres'
    median is between them: the measured bias is 0 to 2 cm and the render's depth plus it lies within the layers."""
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.localize.fine import as_render_gaussians, render_depth_bias, render_view

    g = as_render_gaussians(_plane_discs([2.0, 2.02]))
    cam = Camera.from_hfov(80, 60, math.radians(30))
    T = np.diag([1.0, 1.0, 1.0, 1.0])
    _, d, _ = render_view(g, cam, T)
    assert abs(np.median(d[d > 0]) - 2.0) < 0.004
    b = render_depth_bias(g, cam, T, d)
    assert 0.0 <= b <= 0.021
    single = as_render_gaussians(_plane_discs([2.0]))
    _, d1, _ = render_view(single, cam, T)
    assert abs(render_depth_bias(single, cam, T, d1)) < 0.002


def test_icp_to_map_recovers_a_known_pose_on_a_room_corner(room):
    """ICP of the exact goal depth against the corner's disc centres: from 2 cm / 1 deg alone, and from 4 cm / 2 deg
    with 3D pairs (as the localizer hands over), within 3 mm / 0.15 deg (measured 1.1 mm / 0.07 deg: the goal depth
    is a render). The pair term alone reaches the exact pose (its Jacobian)."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.icp import icp_to_map, map_points

    g, cam, T, _, depth = room
    (dT,) = _perturbations(1, 0.02, 1.0, seed=5)
    M, N = map_points(g, T @ dT, cam, 20000, margin_px=-16)
    T1, info = icp_to_map(depth, cam, M, N, T @ dT)
    dt, dr = se3.pose_error(T1, T)
    assert dt < 0.003 and math.degrees(dr) < 0.15, (dt, math.degrees(dr), info)
    assert info["inlier_fraction"] > 0.5 and info["min_eigenvalue"] > 1e-3
    rng = np.random.default_rng(0)
    uv = np.column_stack([rng.integers(10, 310, 80), rng.integers(10, 230, 80)]).astype(float)
    z = depth[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    P = cam.backproject(uv[z > 0], z[z > 0])
    Q = P @ T[:3, :3].T + T[:3, 3]
    (dT,) = _perturbations(1, 0.04, 2.0, seed=5)
    M, N = map_points(g, T @ dT, cam, 20000, margin_px=-16)
    T2, _ = icp_to_map(depth, cam, M, N, T @ dT, pair_P=P, pair_Q=Q, pair_weight=1.0)
    dt, dr = se3.pose_error(T2, T)
    assert dt < 0.003 and math.degrees(dr) < 0.15, (dt, math.degrees(dr))
    T3 = T @ dT
    for _ in range(5):
        T3, _ = _pairs_only_step(T3, P, Q)
    assert se3.pose_error(T3, T)[0] < 1e-6


def _pairs_only_step(T, P, Q):
    """One Gauss-Newton step of the point-to-point pair term with the Jacobian icp_to_map uses."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.icp import _hat_row

    pp = P @ T[:3, :3].T + T[:3, 3]
    e = pp - Q
    H = np.zeros((6, 6))
    gr = np.zeros(6)
    for k in range(3):
        J = np.zeros((len(pp), 6))
        J[:, k] = 1.0
        J[:, 3:] = _hat_row(pp, k)
        H += J.T @ J
        gr += J.T @ e[:, k]
    return se3.se3_exp(-np.linalg.solve(H, gr)) @ T, None


def test_hat_row_is_the_derivative_of_the_rotated_point():
    """d (Exp(phi) p)_k / d phi at 0, by finite differences, equals _hat_row(p, k)."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.icp import _hat_row

    p = np.array([[0.3, -1.2, 2.0]])
    h = 1e-6
    for k in range(3):
        num = np.zeros(3)
        for j in range(3):
            d = np.zeros(6)
            d[3 + j] = h
            num[j] = ((se3.se3_exp(d)[:3, :3] @ p[0])[k] - (se3.se3_exp(-d)[:3, :3] @ p[0])[k]) / (2 * h)
        np.testing.assert_allclose(_hat_row(p, k)[0], num, atol=1e-8)


def test_fine_dense_stage_is_kept_on_the_synthetic_room(room):
    """With goal depth the dense stage runs after the first matching iteration and is kept: within 3 mm /
    0.15 deg from 30 cm / 10 deg."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.fine import FineLocalizer
    from iglnav_geo.localize.types import GoalImage

    g, cam, T, rgb, depth = room
    (dT,) = _perturbations(1, 0.3, 10.0, seed=3)
    res = FineLocalizer(g).localize(GoalImage(rgb, depth, cam), T @ dT)
    assert res.status == "localized", res.reason
    assert res.info["icp"]["kept"], res.info["icp"]
    dt, dr = se3.pose_error(res.T_world_cam, T)
    assert dt < 0.003 and math.degrees(dr) < 0.15, (dt, math.degrees(dr))


def test_verification_render_rejects_a_pose_the_fresh_matches_disagree_with(room):
    """The verification render at the true pose agrees (most fresh pairs within ransac_m); at a pose 20 cm off
    it does not: not_localized with the reason."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize import fine_steps as S
    from iglnav_geo.localize.fine import FineLocalizer, as_render_gaussians

    g, cam, T, rgb, depth = room
    loc = FineLocalizer(g)
    ctx = S.StepContext(as_render_gaussians(g), loc.matcher, loc.config)
    goal = S.Goal(rgb, depth, cam)
    v = S.verify(ctx, goal, T)
    assert (v.ok, v.reason) == (True, "")
    assert v.to_dict()["fraction"] > 0.8
    v = S.verify(ctx, goal, T @ se3.se3_exp(np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.0])))
    assert not v.ok and "verification render" in v.reason


@pytest.mark.parametrize("robust", ["huber", "cauchy"])
def test_irls_presolve_reaches_the_gtsam_solution(robust):
    """The numpy IRLS pre-solve (viewpoints fixed) lands where GTSAM's Levenberg-Marquardt alone does: the two
    solutions agree within 0.05 mm / 0.001 deg, and so do the whitened residual norms returned per pair."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.fine import pair_covariance, point_pair_error, solve_pose_graph, viewpoints_around

    rng = np.random.default_rng(3)
    T_true = se3.make_pose(se3.so3_exp([-0.2, 0.1, 0.05]), [0.5, -1.0, 1.2])
    views = viewpoints_around(T_true @ se3.se3_exp([0.04, 0.02, 0, 0, 0.03, 0]), 2, 0.15, 2.0)
    pairs, covs = [], []
    for i in range(200):
        p = np.array([rng.uniform(-1, 1), rng.uniform(-0.8, 0.8), rng.uniform(1, 3)])
        w = T_true[:3, :3] @ p + T_true[:3, 3]
        V = views[i % 2]
        q = V[:3, :3].T @ (w - V[:3, 3]) + rng.normal(size=3) * (0.3 if i % 8 == 0 else 0.004)
        pairs.append((i % 2, p, q))
        covs.append(pair_covariance(p, 1.5, 300.0, 0.02))
    T0 = T_true @ se3.se3_exp([0.08, -0.06, 0.05, 0.06, -0.04, 0.03])
    Ta, ra = solve_pose_graph(T0, views, pairs, covs, robust, 1.345, presolve=False)
    Tb, rb = solve_pose_graph(T0, views, pairs, covs, robust, 1.345, presolve=True)
    dt, dr = se3.pose_error(Ta, Tb)
    assert dt < 5e-5 and math.degrees(dr) < 1e-3, (dt, math.degrees(dr))
    j, p, q = pairs[5]
    Wh = np.linalg.cholesky(np.linalg.inv(covs[5])).T
    # (the solved viewpoints may move within their 0.1 mm priors: a few thousandths of a whitened unit)
    assert abs(rb[5] - np.linalg.norm(Wh @ point_pair_error(Tb, views[j], p, q))) < 0.02
    assert np.allclose(ra, rb, atol=0.02)


def test_matcher_caches_the_goal_features_and_not_a_changed_image(room):
    """Image a (the goal) is detected once per matcher: a second match against the same goal serves its features
    from the cache with the same result; a changed goal image is detected afresh."""
    from iglnav_geo.localize.fine import render_view
    from iglnav_geo.localize.matching import make_matcher

    g, cam, T, rgb, depth = room
    from iglnav_geo.geometry import se3

    r_rgb, _, r_mask = render_view(g, cam, T @ se3.se3_exp([0.05, 0, 0, 0, 0.02, 0]))
    for name in ("orb", "sift"):
        m = make_matcher(name, seed=0)
        a = m.match(rgb, r_rgb, None, r_mask)
        b = m.match(rgb, r_rgb, None, r_mask)
        assert not a.info["features_a_cached"] and b.info["features_a_cached"]
        assert np.array_equal(a.uv_a, b.uv_a) and np.array_equal(a.inliers, b.inliers)
        changed = rgb.copy()
        changed[:40] = 0
        c = m.match(changed, r_rgb, None, r_mask)
        assert not c.info["features_a_cached"]


def test_first_iteration_without_a_rigid_pose_bootstraps_from_absolute_pose(room, monkeypatch):
    """When the first iteration's 3D pairs give no rigid pose (here: the rigid RANSAC is made to fail on every
    call until the bootstrap runs: the first render and each of its nine retry views, pooled one at a time and
    each view sampled alone), a pycolmap absolute pose on the same matches becomes the next start, and the loop
    then localizes from there (within 5 mm / 0.2 deg); with the bootstrap off the goal is not localized."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize import fine as F
    from iglnav_geo.localize import fine_steps as S
    from iglnav_geo.localize.fine_config import SolveConfig
    from iglnav_geo.localize.types import GoalImage

    g, cam, T, rgb, depth = room
    real = S.ransac_rigid
    (dT,) = _perturbations(1, 0.3, 10.0, seed=4)
    real_boot = S.bootstrap_pnp
    for boot in (True, False):
        calls = {"n": 0, "booted": False}

        def failing(p, q, *a, **k):
            calls["n"] += 1
            if not calls["booted"]:
                return np.eye(4), np.zeros(len(p), bool)
            return real(p, q, *a, **k)

        def booting(*a, **k):
            calls["booted"] = True
            return real_boot(*a, **k)

        monkeypatch.setattr(S, "ransac_rigid", failing)
        monkeypatch.setattr(S, "bootstrap_pnp", booting)
        cfg = F.FineConfig(solve=SolveConfig(bootstrap_pnp=boot, bootstrap_geometry=False))
        res = F.FineLocalizer(g, cfg).localize(GoalImage(rgb, depth, cam), T @ dT)
        if boot:
            assert res.iterations[0].bootstrap == "pnp" and res.iterations[0].bootstrap_pnp_inliers >= 15
            assert res.status == "localized", res.reason
            dt, dr = se3.pose_error(res.T_world_cam, T)
            assert dt < 0.005 and math.degrees(dr) < 0.2, (dt, math.degrees(dr))
        else:
            assert res.status == "not_localized" and "too few consistent" in res.reason
            assert res.iterations[0].retry_views == 9 and calls["n"] == 1 + sum(2 + k for k in range(1, 10))


def test_batched_rigid_ransac_matches_kabsch_and_rejects_outliers():
    """Batched Kabsch equals the single one (1e-12); RANSAC with a third of the pairs gross outliers keeps the
    inliers (at least 95% of them, no outlier) and recovers the pose within 2 mm / 0.1 deg."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.geometry.align import rigid_fit as kabsch
    from iglnav_geo.geometry.align import rigid_fit_batch as kabsch_batch
    from iglnav_geo.localize.pose_graph import ransac_rigid

    rng = np.random.default_rng(5)
    T = se3.se3_exp(np.array([0.3, -0.1, 0.2, 0.1, 0.2, -0.05]))
    p = rng.uniform(-1, 1, (150, 3)) + [0, 0, 2]
    q = p @ T[:3, :3].T + T[:3, 3] + rng.normal(0, 0.004, (150, 3))
    out = np.zeros(150, bool)
    out[::3] = True
    q[out] += rng.normal(0, 0.5, (out.sum(), 3)) + 0.2
    R, t = kabsch_batch(np.stack([p[:7], p[7:14]]), np.stack([q[:7], q[7:14]]))
    K = kabsch(p[7:14], q[7:14])
    assert np.abs(R[1] - K[:3, :3]).max() < 1e-12 and np.abs(t[1] - K[:3, 3]).max() < 1e-12
    Tr, inl = ransac_rigid(p, q, 0.03, 200, np.random.default_rng(0))
    assert not (inl & out).any() and inl[~out].mean() >= 0.95
    dt, dr = se3.pose_error(Tr, T)
    assert dt < 0.002 and math.degrees(dr) < 0.1, (dt, math.degrees(dr))


def test_retry_views_are_rendered_one_at_a_time_until_the_pool_agrees(room, monkeypatch):
    """The first render's 3D pairs give no rigid pose (the rigid RANSAC is made to fail on its first four calls:
    the first render, then the first retry view pooled with it and each of the two views alone): the second retry
    view makes the pool agree, so only 2 of the 9 retry views are rendered (the first of them the start itself,
    its view widened by ``retry.margin_deg``); the pose from the retry gets one more matching iteration before the
    dense stage, and the goal is localized within 5 mm / 0.2 deg."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize import fine as F
    from iglnav_geo.localize import fine_steps as S
    from iglnav_geo.localize.fine_config import SolveConfig
    from iglnav_geo.localize.types import GoalImage

    g, cam, T, rgb, depth = room
    real = S.ransac_rigid
    calls = {"n": 0}

    def failing(p, q, *a, **k):
        calls["n"] += 1
        if calls["n"] <= 4:
            return np.eye(4), np.zeros(len(p), bool)
        return real(p, q, *a, **k)

    monkeypatch.setattr(S, "ransac_rigid", failing)
    real_render, widths = S.render_view, []

    def render(g_, camera, *a, **k):
        widths.append(camera.width)
        return real_render(g_, camera, *a, **k)

    monkeypatch.setattr(S, "render_view", render)
    (dT,) = _perturbations(1, 0.2, 8.0, seed=5)
    cfg = F.FineConfig(solve=SolveConfig(bootstrap_pnp=False))
    res = F.FineLocalizer(g, cfg).localize(GoalImage(rgb, depth, cam), T @ dT)
    assert res.iterations[0].retry_views == 2
    assert widths[1] > widths[0] and widths[2] == widths[0], widths   # the widened start, then a moved view
    assert len(res.iterations) == 2 and "retry_views" not in res.iterations[1].to_dict()
    assert res.status == "localized", res.reason
    dt, dr = se3.pose_error(res.T_world_cam, T)
    assert dt < 0.005 and math.degrees(dr) < 0.2, (dt, math.degrees(dr))


def test_wide_camera_widens_the_view_by_the_margin_on_every_side():
    """Same focal; each image edge's ray turned out by the margin (within the rounding to whole pixels, 0.2 deg);
    no margin: None (the goal camera itself)."""
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.localize.fine import wide_camera

    cam = Camera(320, 240, 262.75, 262.75, 159.5, 119.5)
    assert wide_camera(cam, 0.0) is None
    w = wide_camera(cam, 15.0)
    assert (w.fx, w.fy) == (cam.fx, cam.fy)
    for c0, c1, n0, n1 in ((cam.cx, w.cx, cam.width, w.width), (cam.cy, w.cy, cam.height, w.height)):
        for e0, e1 in (((c0 + 0.5), (c1 + 0.5)), ((n0 - 0.5 - c0), (n1 - 0.5 - c1))):
            turned = math.degrees(math.atan(e1 / cam.fx) - math.atan(e0 / cam.fx))
            assert abs(turned - 15.0) < 0.2, turned


@pytest.mark.parametrize("min_inliers, iterations", [(0, 1), (10 ** 6, 2)])
def test_a_pose_from_few_consistent_pairs_gets_one_more_matching_iteration(room, min_inliers, iterations):
    """``converge.handoff_min_inliers``: a first pose with fewer consistent pairs than this is re-rendered and
    matched once more before the dense stage (exactly once: then it hands over whatever the count)."""
    from iglnav_geo.localize.fine import FineConfig, FineLocalizer
    from iglnav_geo.localize.fine_config import ConvergeConfig
    from iglnav_geo.localize.types import GoalImage

    g, cam, T, rgb, depth = room
    (dT,) = _perturbations(1, 0.1, 4.0, seed=6)
    cfg = FineConfig(converge=ConvergeConfig(handoff_min_inliers=min_inliers))
    res = FineLocalizer(g, cfg).localize(GoalImage(rgb, depth, cam), T @ dT)
    assert res.status == "localized", res.reason
    assert len(res.iterations) == iterations
    assert res.info["icp"]["kept"]


def test_a_pose_the_render_at_it_does_not_confirm_is_not_localized(room, monkeypatch):
    """Without goal depth the pooled 2D-3D pose converges on the first render's pairs alone when the later renders
    give none (here: their matches are dropped): the render at the final pose does not confirm it, so the goal is
    not localized; the same start with every render kept is localized within 1 cm / 0.5 deg."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize import fine as F
    from iglnav_geo.localize import fine_steps as S
    from iglnav_geo.localize.types import GoalImage

    g, cam, T, rgb, _ = room
    (dT,) = _perturbations(1, 0.1, 4.0, seed=7)
    res = F.FineLocalizer(g, F.FineConfig()).localize(GoalImage(rgb, None, cam), T @ dT)
    assert res.status == "localized", res.reason
    dt, dr = se3.pose_error(res.T_world_cam, T)
    assert dt < 0.01 and math.degrees(dr) < 0.5, (dt, math.degrees(dr))
    assert res.iterations[-1].fresh_inliers >= 15

    real = S.observe
    calls = {"n": 0}

    def first_only(*a, **k):
        obs = real(*a, **k)
        calls["n"] += 1
        if calls["n"] > 1:
            for o in obs:
                for key in ("uv_goal", "uv_render", "q_cam", "X_world"):
                    setattr(o, key, getattr(o, key)[:0])
        return obs

    monkeypatch.setattr(S, "observe", first_only)
    res = F.FineLocalizer(g, F.FineConfig()).localize(GoalImage(rgb, None, cam), T @ dT)
    assert res.status == "not_localized" and "does not confirm" in res.reason, res.reason
    assert res.iterations[-1].fresh_inliers == 0 and res.confidence == 0.0


def test_a_dense_stage_that_disagrees_is_settled_by_matching_again_at_its_pose(room, monkeypatch):
    """The dense stage is made to disagree once (its pose put at the truth, the matching pose refused): the
    loop matches again from the dense pose, the gates pass there and the goal is localized within 5 mm / 0.2 deg
    (``info["rematch"]`` says so); with ``rematch_iterations = 0`` the same goal is not localized."""
    import dataclasses

    from iglnav_geo.geometry import se3
    from iglnav_geo.localize import fine as F
    from iglnav_geo.localize import fine_steps as S
    from iglnav_geo.localize.types import GoalImage

    g, cam, T, rgb, depth = room
    real = S.dense_refine
    (dT,) = _perturbations(1, 0.1, 4.0, seed=6)
    for n in (2, 0):
        calls = {"n": 0}

        def disagreeing(ctx, d):
            calls["n"] += 1
            out = real(ctx, d)
            if calls["n"] == 1:
                return dataclasses.replace(out, T=d.T, kept=False, disagrees=True, reason="made to disagree",
                                           T_dense=T)
            return out

        monkeypatch.setattr(S, "dense_refine", disagreeing)
        res = F.FineLocalizer(g, F.FineConfig(rematch_iterations=n)).localize(GoalImage(rgb, depth, cam), T @ dT)
        if n:
            assert res.status == "localized" and res.info["rematch"]["status"] == "localized", res.reason
            dt, dr = se3.pose_error(res.T_world_cam, T)
            assert dt < 0.005 and math.degrees(dr) < 0.2, (dt, math.degrees(dr))
            assert calls["n"] == 2
        else:
            assert res.status == "not_localized" and "disagrees" in res.reason and "rematch" not in res.info

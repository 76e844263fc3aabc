"""The fine stage's named steps one at a time (typed input -> typed output on the synthetic room with its known
pose), the nested FineConfig (the earlier flat keys refused by name), the one PnP function and the one alignment."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from _synthetic_room import corner_room, looking_into, render_goal


@pytest.fixture(scope="module")
def scene():
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.localize import fine_steps as S
    from iglnav_geo.localize.fine import FineLocalizer, as_render_gaussians

    g = corner_room(0)
    cam = Camera.from_hfov(320, 240, math.radians(70))
    T = looking_into()
    rgb, depth = render_goal(g, cam, T)
    loc = FineLocalizer(g)
    ctx = S.StepContext(as_render_gaussians(g), loc.matcher, loc.config)
    return ctx, S.Goal(rgb, depth, cam), T


def _moved(T, t_m=0.0, r_deg=0.0):
    from iglnav_geo.geometry import se3

    return T @ se3.se3_exp(np.array([t_m, 0.0, 0.0, 0.0, math.radians(r_deg), 0.0]))


def _err(A, B):
    from iglnav_geo.geometry import se3

    dt, dr = se3.pose_error(A, B)
    return dt, math.degrees(dr)


def test_match_and_lift_give_pairs_that_agree_with_the_true_pose(scene):
    """match: a render at the goal's own pose and its matches; lift: the verified ones with depth on both sides;
    the goal points moved by the true pose land on their rendered partners (median under 1 cm)."""
    from iglnav_geo.localize import fine_steps as S

    ctx, goal, T = scene
    r = S.match(ctx, goal, T)
    assert r.rgb.shape == goal.rgb.shape and r.depth.shape == goal.depth.shape and len(r.matches) > 0
    v = S.lift(r, goal, 3, ctx.config.matching.max_depth_jump_m, keep_render=True)
    assert v.view == 3 and v.render_rgb is r.rgb and len(v.uv_goal) >= 50
    assert v.matches == len(r.matches) and v.verified == r.matches.n_inliers >= len(v.uv_goal)
    P = goal.camera.backproject(v.uv_goal, v.z_goal)
    d = np.linalg.norm(P @ T[:3, :3].T + T[:3, 3] - v.X_world, axis=1)
    assert np.median(d) < 0.01, np.median(d)
    no_depth = S.lift(r, S.Goal(goal.rgb, None, goal.camera), 0, 0.05)
    assert no_depth.z_goal is None and no_depth.render_rgb is None and len(no_depth.uv_goal) >= len(v.uv_goal)


def test_solve_recovers_the_pose_with_and_without_goal_depth(scene):
    """solve from a start 5 cm / 3 deg off on a view rendered at the truth: the 3D-3D graph within 3 mm /
    0.15 deg, the 2D-3D PnP within 1 cm / 0.5 deg; an empty pool gives no pose and says why."""
    from iglnav_geo.localize import fine_steps as S

    ctx, goal, T = scene
    start = _moved(T, 0.05, 3.0)
    pool = S.observe(ctx, goal, [T])
    sol = S.solve(ctx, S.SolveInput(start, goal.camera, pool, True, False, 0, np.random.default_rng(0)))
    dt, dr = _err(sol.T, T)
    assert dt < 0.003 and dr < 0.15, (dt, dr)
    assert sol.ransac_inliers >= 15 and sol.median_residual_m < 0.01 and len(sol.inlier_masks) == 1
    g2 = S.Goal(goal.rgb, None, goal.camera)
    pool2 = S.observe(ctx, g2, [T])
    sol2 = S.solve(ctx, S.SolveInput(start, goal.camera, pool2, False, False, 0, np.random.default_rng(0)))
    dt, dr = _err(sol2.T, T)
    assert dt < 0.01 and dr < 0.5 and sol2.pnp_inliers >= 15 and sol2.median_reprojection_px < 1.0, (dt, dr)
    empty = [S.View(0, T, *(np.zeros((0, k)) for k in (2, 2, 3, 3)), np.zeros(0), 0, 0, 0.0)]
    none = S.solve(ctx, S.SolveInput(start, goal.camera, empty, True, False, 0, np.random.default_rng(0)))
    assert none.T is None and "too few matches" in none.reason and none.pairs == 0


def test_retry_views_render_until_the_pool_gives_a_pose(scene):
    """retry_views with nothing pooled yet: the first extra view (the start itself, widened by retry.margin_deg)
    already gives a pose; it is pooled and the solution is within 3 mm / 0.15 deg of the truth."""
    from iglnav_geo.localize import fine_steps as S

    ctx, goal, T = scene
    s = S.SolveInput(T, goal.camera, [], True, False, 0, np.random.default_rng(0))
    rr = S.retry_views(ctx, goal, s)
    assert rr.rendered == 1 and len(rr.views) == 1 and s.pool == rr.views and rr.views[0].render_rgb is None
    dt, dr = _err(rr.solution.T, T)
    assert dt < 0.003 and dr < 0.15, (dt, dr)


def test_bootstrap_pnp_gives_a_start_from_the_pooled_pairs(scene):
    """bootstrap_pnp: PnP on the pool's 2D-3D pairs, within 1 cm / 0.5 deg of the truth; none from no pairs."""
    from iglnav_geo.localize import fine_steps as S

    ctx, goal, T = scene
    pool = S.observe(ctx, goal, [_moved(T, 0.1, 4.0)])
    T_b, n = S.bootstrap_pnp(ctx.config, goal.camera, pool)
    dt, dr = _err(T_b, T)
    assert n >= 15 and dt < 0.01 and dr < 0.5, (n, dt, dr)
    empty = [S.View(0, T, *(np.zeros((0, k)) for k in (2, 2, 3, 3)), np.zeros(0), 0, 0, 0.0)]
    assert S.bootstrap_pnp(ctx.config, goal.camera, empty) == (None, 0)


def test_dense_refine_keeps_a_pose_near_the_truth_and_doubts_a_far_move(scene):
    """dense_refine from 1.5 cm / 1 deg off: kept, within 3 mm / 0.15 deg; dense_verdict on an ICP pose 30 cm
    away: not kept, and the matching pose is in doubt (disagrees) with the distance in the reason."""
    from iglnav_geo.localize import fine_steps as S

    ctx, goal, T = scene
    pool = S.observe(ctx, goal, [T])
    sol = S.solve(ctx, S.SolveInput(T, goal.camera, pool, True, False, 0, np.random.default_rng(0)))
    d = S.dense_refine(ctx, S.DenseInput(_moved(T, 0.015, 1.0), goal, pool, sol))
    assert d.kept and not d.disagrees and d.reason == "" and d.points > 1000 and d.pairs >= 15
    dt, dr = _err(d.T, T)
    assert dt < 0.003 and dr < 0.15, (dt, dr)
    assert set(d.to_dict()) == {"kept", "reason", "disagrees", "rounds", "moved_m", "moved_deg",
                                "pair_median_residual_m", "points", "pairs", "seconds"}
    far = S.dense_verdict(ctx.config, T, _moved(T, 0.3), [{"inlier_fraction": 0.9}], 100, None, None, 0.0)
    assert not far.kept and far.disagrees and "moved 30.0 cm" in far.reason and far.T is T


def test_verify_step(scene):
    """verify at the true pose: most fresh pairs agree."""
    from iglnav_geo.localize import fine_steps as S

    ctx, goal, T = scene
    v = S.verify(ctx, goal, T)
    assert v.ok and v.fraction > 0.8 and v.within >= ctx.config.accept.min_inliers


@pytest.mark.slow
def test_polish_step(scene):
    """polish without goal depth from 2 mm off: kept only when its error is lower, and then not further from the
    truth."""
    from iglnav_geo.localize import fine_steps as S

    ctx, goal, T = scene
    g2 = S.Goal(goal.rgb, None, goal.camera)
    start = _moved(T, 0.002)
    p = S.polish(ctx, g2, start)
    assert p.kept == (p.error_after < p.error_before)
    assert p.T is (p.T if p.kept else start)
    assert _err(p.T, T)[0] <= _err(start, T)[0] + 1e-4


def test_accept_confidence_and_the_record():
    """accept: the fresh render must confirm the pose and the residual be under the bound; confidence: half at
    2 x min_inliers, times exp(-(residual / bound)^2); the record leaves out what did not apply."""
    from iglnav_geo.localize import fine_steps as S
    from iglnav_geo.localize.fine_config import FineConfig

    cfg = FineConfig()
    rec = S.IterationRecord(0, "3d-3d", ransac_inliers=30, median_residual_m=0.01, fresh_inliers=30)
    assert S.accept(cfg, rec) == ("localized", "")
    assert S.confidence(cfg, rec) == pytest.approx(0.5 * math.exp(-(1 / 3) ** 2))
    high = S.IterationRecord(0, "3d-3d", ransac_inliers=30, median_residual_m=0.04, fresh_inliers=30)
    assert S.accept(cfg, high)[0] == "not_localized" and "residual 4.0 cm" in S.accept(cfg, high)[1]
    lone = S.IterationRecord(0, "2d-3d", pnp_inliers=40, median_reprojection_px=1.0, fresh_inliers=3)
    assert S.accept(cfg, lone)[0] == "not_localized" and "does not confirm" in S.accept(cfg, lone)[1]
    assert S.IterationRecord(1, "2d-3d", matches=5).to_dict() == {"iteration": 1, "mode": "2d-3d", "matches": 5,
                                                                   "verified": 0, "lifted": 0}


@pytest.mark.parametrize("old, new", [("icp_iterations", "icp.iterations"), ("icp", "icp.enabled"),
                                      ("retry_margin_deg", "retry.margin_deg"), ("min_inliers", "accept.min_inliers"),
                                      ("icp_after", "converge.handoff_after"), ("ransac_m", "solve.ransac_m"),
                                      ("match_width", "matching.match_width")])
def test_the_earlier_flat_keys_are_refused_with_their_new_place(old, new):
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.localize.fine_config import FineConfig

    with pytest.raises(ConfigError, match=f"FineConfig key '{old}' moved to '{new}'") as e:
        FineConfig.from_dict({old: 1})
    sec, sub = new.split(".")
    assert f'{{"{sec}": {{"{sub}": 1}}}}' in str(e.value)


def test_removed_keys_are_refused_and_the_nested_form_round_trips():
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.localize.fine_config import FineConfig, IcpConfig
    from iglnav_geo.pipelines.eval_fine import _fine_config

    for k in ("later_viewpoints", "icp_target", "icp_colour_weight"):
        with pytest.raises(ConfigError, match=f"FineConfig key '{k}' was removed"):
            FineConfig.from_dict({k: 1})
    with pytest.raises(ConfigError, match="moved to 'icp.iterations'"):
        _fine_config({"fine": {"icp_iterations": 3}})     # a saved R.json's options
    with pytest.raises(ConfigError, match="unknown field"):
        FineConfig.from_dict({"icp": {"icp_iterations": 3}})
    cfg = FineConfig.from_dict({"matcher": "sift", "icp": {"iterations": 5, "max_dist_m": [0.2, 0.01]}})
    assert cfg.icp == IcpConfig(iterations=5, max_dist_m=(0.2, 0.01)) and cfg.matcher == "sift"
    assert FineConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg      # what pose.json saves
    assert FineConfig(**FineConfig().to_dict()) == FineConfig()                   # nested dicts become the steps
    with pytest.raises(ConfigError, match="accept.min_inliers"):
        FineConfig.from_dict({"accept": {"min_inliers": 2}})


def test_solve_pnp_both_solvers_recover_a_known_pose():
    """solve_pnp on exact 2D-3D pairs with 20% outliers: colmap and epnp within 1e-6 m, inlier masks right; the
    epnp solver refuses refine_focal, an unknown solver is refused."""
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.geometry import se3
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.localize.pnp import solve_pnp

    rng = np.random.default_rng(3)
    cam = Camera.from_hfov(320, 240, math.radians(70))
    T = se3.se3_exp(np.array([0.3, -0.1, 0.2, 0.1, -0.2, 0.05]))
    pc = np.c_[rng.uniform(-1, 1, (120, 2)), rng.uniform(1.5, 4.0, 120)]
    X = pc @ T[:3, :3].T + T[:3, 3]
    uv, _ = cam.project(pc)
    bad = rng.random(120) < 0.2
    uv[bad] += rng.uniform(20, 60, (bad.sum(), 2))
    for solver in ("colmap", "epnp"):
        r = solve_pnp(uv, X, cam, 2.0, solver=solver)
        assert np.abs(r.T_world_cam - T).max() < 1e-6, solver
        assert np.array_equal(r.inliers, ~bad) and r.n_inliers == (~bad).sum()
    with pytest.raises(ConfigError):
        solve_pnp(uv, X, cam, 2.0, solver="epnp", refine_focal=True)
    with pytest.raises(ConfigError):
        solve_pnp(uv, X, cam, 2.0, solver="p3p")


def test_one_alignment_serves_rigid_similarity_and_trajectories():
    """fit_similarity recovers a similarity; rigid_fit / rigid_fit_batch are its rigid case; align_trajectory
    and apply_similarity move poses onto the reference (traj_metrics and pseudo_gt call the same functions)."""
    from iglnav_geo.data import pseudo_gt
    from iglnav_geo.geometry import align, se3
    from iglnav_geo.odometry import traj_metrics

    rng = np.random.default_rng(5)
    src = rng.normal(size=(40, 3))
    R = se3.so3_exp(np.array([0.2, -0.4, 0.3]))
    t = np.array([1.0, 2.0, -0.5])
    R1, t1, s1 = align.fit_similarity(src, 1.7 * src @ R.T + t, with_scale=True)
    np.testing.assert_allclose(R1, R, atol=1e-12)
    np.testing.assert_allclose(t1, t, atol=1e-12)
    assert s1 == pytest.approx(1.7, rel=1e-12)
    T = align.rigid_fit(src, src @ R.T + t)
    Rb, tb = align.rigid_fit_batch(src[None], (src @ R.T + t)[None])
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(Rb[0], T[:3, :3], atol=1e-12)
    np.testing.assert_allclose(tb[0], T[:3, 3], atol=1e-12)
    poses = np.stack([se3.se3_exp(rng.normal(size=6)) for _ in range(10)])
    moved = align.apply_similarity(R, t, 1.0, poses)
    np.testing.assert_allclose(align.align_trajectory(poses, moved), moved, atol=1e-10)
    np.testing.assert_allclose(traj_metrics.align_trajectory(poses, moved), moved, atol=1e-10)
    assert pseudo_gt.apply_similarity is align.apply_similarity and traj_metrics.umeyama(src, src)[2] == 1.0


def test_handoff_after_hands_over_after_that_many_iterations(scene):
    """converge.handoff_after (1): the dense stage takes over after the first matching iteration; at 0 only the
    step rule (under handoff_m / handoff_deg, from the second iteration) hands over, one iteration or more later.
    Both localize within 3 mm / 0.15 deg."""
    from iglnav_geo.localize.fine import FineConfig, FineLocalizer
    from iglnav_geo.localize.fine_config import ConvergeConfig
    from iglnav_geo.localize.types import GoalImage

    ctx, goal, T = scene
    start = _moved(T, 0.1, 4.0)
    counts = {}
    for after in (1, 0):
        loc = FineLocalizer(ctx.gaussians, FineConfig(converge=ConvergeConfig(handoff_after=after)))
        res = loc.localize(GoalImage(goal.rgb, goal.depth, goal.camera), start)
        assert res.status == "localized" and res.info["icp"]["kept"], res.reason
        dt, dr = _err(res.T_world_cam, T)
        assert dt < 0.003 and dr < 0.15, (after, dt, dr)
        counts[after] = len(res.iterations)
    assert counts[1] == 1 and counts[0] >= 2, counts


def test_pooled_ransac_finds_the_one_view_that_agrees_among_wrong_ones():
    """A pool of one view whose 25 pairs agree with a pose and four views of 60 random pairs each: the pooled
    rigid RANSAC (40 samples) misses the 25 (a minimal sample from the pool is all inliers 1 time in ~800); sampling
    each view alone finds them, scores the pose on the whole pool and keeps all 25 inliers and no outlier, within
    2 mm / 0.1 deg of the pose."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.fine_steps import pooled_ransac
    from iglnav_geo.localize.pose_graph import ransac_rigid

    rng = np.random.default_rng(3)
    T = se3.se3_exp(np.array([0.2, -0.1, 0.05, 0.05, -0.1, 0.02]))
    good = rng.uniform(-1, 1, (25, 3)) + [0, 0, 2]
    P = [rng.uniform(-1, 1, (60, 3)) + [0, 0, 2] for _ in range(2)] + [good]
    P += [rng.uniform(-1, 1, (60, 3)) + [0, 0, 2] for _ in range(2)]
    Q = [p @ T[:3, :3].T + T[:3, 3] + rng.normal(0, 0.003, p.shape) if p is good else rng.uniform(-1, 1, p.shape)
         for p in P]
    Pc, Qc = np.concatenate(P), np.concatenate(Q)
    truth = np.zeros(len(Pc), bool)
    truth[120:145] = True
    _, inl0 = ransac_rigid(Pc, Qc, 0.02, 40, np.random.default_rng(0))
    assert inl0.sum() < 15
    Tr, inl = pooled_ransac(Pc, Qc, [len(p) for p in P], 0.02, 40, 15, np.random.default_rng(0))
    assert inl[truth].all() and not inl[~truth].any(), (inl[truth].sum(), inl[~truth].sum())
    dt, dr = _err(Tr, T)
    assert dt < 0.002 and dr < 0.1, (dt, dr)


def test_geometry_start_registers_the_goal_depth_to_the_map(scene):
    """``geometry_start`` (no feature matches): from a start 15 cm / 5.6 deg off the goal depth registered to the
    map's surface lands within 1 cm / 0.5 deg of the truth with a fitness above 0.5; a start looking at nothing the
    map holds gives no pose and says why."""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.global_reg import geometry_start

    ctx, goal, T = scene
    start = T @ se3.se3_exp(np.array([0.125, -0.075, 0.05, 0.05, -0.075, 0.04]))
    r = geometry_start(ctx.gaussians, goal.depth, goal.camera, start)
    assert r.T is not None and r.fitness > 0.5, (r.reason, r.fitness)
    dt, dr = _err(r.T, T)
    assert dt < 0.01 and dr < 0.5, (dt, dr)
    away = se3.look_at([30.0, 30.0, 1.0], [31.0, 30.0, 1.0])
    r = geometry_start(ctx.gaussians, goal.depth, goal.camera, away)
    assert r.T is None and "too few points" in r.reason and r.map_points == 0

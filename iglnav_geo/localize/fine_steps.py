"""The fine stage's named steps, each a function from a typed input to a typed output.

``match`` (render at a viewpoint, match the goal photo with the render) -> ``lift`` (the matches as 2D-3D / 3D-3D
pairs: :class:`View`) -> ``solve`` (the pose from the pooled views: :class:`Solution`) -> ``retry_views`` (more
views when the first render is not enough) / ``bootstrap_pnp`` (a PnP start when the rigid fit fails) ->
``dense_refine`` (ICP against the map: :class:`DenseResult`) -> ``verify`` (:class:`VerifyResult`) -> ``polish``
(:class:`PolishResult`). :class:`IterationRecord` is what one matching iteration reports (``pose.json``'s
``iterations``). :class:`FineLocalizer <iglnav_geo.localize.fine.FineLocalizer>` runs them in that order.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Optional

import numpy as np

from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.localize.fine_config import FineConfig
from iglnav_geo.localize.pnp import reprojection_px, solve_pnp
from iglnav_geo.localize.pose_graph import pair_covariance, ransac_rigid, refit_rigid, solve_pose_graph
from iglnav_geo.localize.views import render_depth_bias, render_view, retry_viewpoints, sample_depth, wide_camera


# ---------------------------------------------------------------------------------------------- typed records
@dataclass
class Goal:
    """The goal photo at the matched scale: rgb (H, W, 3) uint8, depth (H, W) float32 metres or None, camera."""

    rgb: np.ndarray
    depth: Optional[np.ndarray]
    camera: Camera


@dataclass
class StepContext:
    """What every step reads: the (culled) render Gaussians, the matcher and the config."""

    gaussians: object
    matcher: object
    config: FineConfig


@dataclass
class Rendered:
    """``match``'s output: the render at ``T_view`` (rgb, depth shifted by ``depth_bias_m``, coverage mask) and
    its matches with the goal photo (a :class:`~iglnav_geo.localize.matching.Matches`)."""

    T_view: np.ndarray
    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    depth_bias_m: float
    matches: object
    camera: Camera


@dataclass
class View:
    """``lift``'s output: one rendered view's verified matches with depth on both sides (goal depth optional).
    ``uv_goal`` / ``uv_render`` (N, 2) pixels, ``q_cam`` (N, 3) rendered points in the view's camera frame,
    ``X_world`` (N, 3) the same in the world, ``z_goal`` (N,) goal depth or None; ``matches`` / ``verified``: the
    matcher's counts before lifting; ``render_rgb``: the render, kept for the first view of an iteration."""

    view: int
    T_view: np.ndarray
    uv_goal: np.ndarray
    uv_render: np.ndarray
    q_cam: np.ndarray
    X_world: np.ndarray
    z_goal: Optional[np.ndarray]
    matches: int
    verified: int
    depth_bias_m: float
    render_rgb: Optional[np.ndarray] = None


@dataclass
class Solution:
    """``solve``'s output: the new pose (None when the pairs give none, then ``reason`` says why), the camera
    (refined focal without goal depth), per-view inlier masks over the pool, and the numbers it reports."""

    T: Optional[np.ndarray]
    camera: Optional[Camera] = None
    reason: str = ""
    inlier_masks: Optional[list] = None
    pairs: int = 0
    ransac_inliers: Optional[int] = None
    factors: Optional[int] = None
    views: Optional[int] = None
    median_residual_m: Optional[float] = None
    factor_inliers: Optional[int] = None
    pnp_inliers: Optional[int] = None
    median_reprojection_px: Optional[float] = None


SOLUTION_FIELDS = ("pairs", "ransac_inliers", "factors", "views", "median_residual_m", "factor_inliers",
                   "pnp_inliers", "median_reprojection_px")


@dataclass
class IterationRecord:
    """One matching iteration (``pose.json``'s ``iterations``; fields that did not apply are left out)."""

    iteration: int
    mode: str                                   # "3d-3d" (goal depth) | "2d-3d"
    matches: int = 0                            # matcher output over this iteration's renders
    verified: int = 0                           # ... verified by the matcher (ratio test, geometry)
    lifted: int = 0                             # ... with depth where needed
    pairs: Optional[int] = None                 # pairs in the pool the pose came from
    ransac_inliers: Optional[int] = None
    factors: Optional[int] = None
    views: Optional[int] = None
    median_residual_m: Optional[float] = None
    factor_inliers: Optional[int] = None
    pnp_inliers: Optional[int] = None
    median_reprojection_px: Optional[float] = None
    retry_views: Optional[int] = None           # extra views rendered by retry_views
    bootstrap_pnp_inliers: Optional[int] = None
    bootstrap_geometry_fitness: Optional[float] = None
    bootstrap: Optional[str] = None             # "pnp" | "geometry": this iteration only gave the next start
    fresh_inliers: Optional[int] = None         # inliers among this iteration's own renders
    step_m: Optional[float] = None
    step_deg: Optional[float] = None
    focal_px: Optional[float] = None
    seconds: Optional[float] = None

    def add(self, views: list) -> None:
        """Count the views' matches into this record."""
        self.matches += sum(v.matches for v in views)
        self.verified += sum(v.verified for v in views)
        self.lifted += sum(len(v.uv_goal) for v in views)

    def take(self, sol: Solution) -> None:
        """Copy the solution's numbers."""
        for k in SOLUTION_FIELDS:
            v = getattr(sol, k)
            if v is not None:
                setattr(self, k, v)

    def to_dict(self) -> dict:
        return {k: v for k, v in asdict(self).items() if v is not None}


@dataclass
class DenseResult:
    """``dense_refine``'s output: the pose to keep (ICP's, or the matching pose when it is not kept), why not,
    whether the dense stage disagrees with the matching pose (then the goal is not localized), the ICP rounds."""

    T: np.ndarray
    kept: bool
    reason: str
    disagrees: bool
    rounds: list
    moved_m: float
    moved_deg: float
    pair_median_residual_m: float
    points: int
    pairs: int
    seconds: float
    T_dense: Optional[np.ndarray] = None    # the ICP pose whatever the verdict

    def to_dict(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k not in ("T", "T_dense")}


@dataclass
class VerifyResult:
    """``verify``'s output: the fresh pairs of one render at the final pose and how many agree with it."""

    ok: bool
    reason: str
    pairs: int
    within: int
    fraction: float
    median_m: Optional[float]
    seconds: float

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("pairs", "within", "fraction", "median_m", "seconds")}


@dataclass
class PolishResult:
    """``polish``'s output: the pose to keep and whether the polished one was kept (and the errors compared)."""

    T: np.ndarray
    kept: bool
    reason: Optional[str] = None
    error_before: Optional[float] = None
    error_after: Optional[float] = None
    moved_m: Optional[float] = None

    def to_dict(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k != "T" and v is not None}


@dataclass
class SolveInput:
    """``solve``'s input: the current estimate, the camera, the pooled views, and the mode."""

    T: np.ndarray
    camera: Camera
    pool: list
    use_depth: bool
    refine_focal: bool
    iteration: int
    rng: np.random.Generator = field(repr=False, default=None)


# ---------------------------------------------------------------------------------------------- match + lift
def match(ctx: StepContext, goal: Goal, T_view: np.ndarray, render_camera: Optional[Camera] = None) -> Rendered:
    """Render the map at ``T_view`` (with ``render_camera``, default the goal's) and match the goal photo with it."""
    cfg = ctx.config.matching
    rcam = goal.camera if render_camera is None else render_camera
    r_rgb, r_depth, r_mask = render_view(ctx.gaussians, rcam, T_view, ctx.config.backend, ctx.config.depth_mode,
                                         cfg.min_alpha)
    bias = 0.0
    if cfg.depth_bias == "map":
        bias = render_depth_bias(ctx.gaussians, rcam, T_view, r_depth)
        r_depth = np.where(r_depth > 0, r_depth + bias, 0.0).astype(np.float32)
    m = ctx.matcher.match(goal.rgb, r_rgb, None if goal.depth is None else goal.depth > 0, r_mask)
    return Rendered(T_view, r_rgb, r_depth, r_mask, bias, m, rcam)


def lift(r: Rendered, goal: Goal, view_id: int, max_depth_jump_m: float, keep_render: bool = False) -> View:
    """The render's verified matches with rendered depth (and goal depth, where the goal has it) as a View."""
    m = r.matches
    keep = m.inliers
    zr = sample_depth(r.depth, m.uv_b[keep], max_depth_jump_m)
    ok = zr > 0
    zg = None
    if goal.depth is not None:
        zg = sample_depth(goal.depth, m.uv_a[keep], max_depth_jump_m)
        ok &= zg > 0
    uv_a, uv_b = m.uv_a[keep][ok], m.uv_b[keep][ok]
    q_cam = r.camera.backproject(uv_b, zr[ok])
    V = r.T_view
    return View(view_id, V, uv_a, uv_b, q_cam, q_cam @ V[:3, :3].T + V[:3, 3], None if zg is None else zg[ok],
                len(m), m.n_inliers, r.depth_bias_m, r.rgb if keep_render else None)


def observe(ctx: StepContext, goal: Goal, views: list, first_id: int = 0,
            render_camera: Optional[Camera] = None) -> list:
    """``match`` + ``lift`` at each viewpoint of ``views``; the first keeps its render."""
    jump = ctx.config.matching.max_depth_jump_m
    return [lift(match(ctx, goal, V, render_camera), goal, first_id + k, jump, keep_render=k == 0)
            for k, V in enumerate(views)]


# ---------------------------------------------------------------------------------------------- solve
def solve(ctx: StepContext, s: SolveInput) -> Solution:
    """The pose from the pooled views: :func:`solve_3d` with goal depth (and a known focal), else :func:`solve_2d`."""
    return solve_3d(ctx.config, s) if s.use_depth else solve_2d(ctx.config, s)


def solve_3d(cfg: FineConfig, s: SolveInput) -> Solution:
    """Rigid RANSAC on the pooled 3D pairs, then the robust point-pair graph from the better of the RANSAC pose
    and the estimate (median inlier distance), over at most ``solve.max_factors`` pairs."""
    sc, T, cam = cfg.solve, s.T, s.camera
    p = [cam.backproject(o.uv_goal, o.z_goal) for o in s.pool]
    P = np.concatenate(p)
    Q = np.concatenate([o.X_world for o in s.pool])
    n = len(P)
    need = cfg.accept.min_inliers
    if n < need:
        return Solution(None, reason=f"too few matches: {n} verified 3D pairs at iteration {s.iteration} "
                                     f"(need {need})", pairs=n)
    T_r, inl = pooled_ransac(P, Q, [len(x) for x in p], sc.ransac_m, sc.ransac_iterations, need, s.rng)
    if inl.sum() < need:
        return Solution(None, reason=f"too few consistent matches: {int(inl.sum())} of {n} 3D pairs agree on one "
                                     f"pose (need {need})", pairs=n, ransac_inliers=int(inl.sum()))
    # start from the RANSAC pose only where the current estimate is worse on the inliers
    e_cur = np.median(np.linalg.norm(P[inl] @ T[:3, :3].T + T[:3, 3] - Q[inl], axis=1))
    e_r = np.median(np.linalg.norm(P[inl] @ T_r[:3, :3].T + T_r[:3, 3] - Q[inl], axis=1))
    T0 = T_r if e_r < e_cur else T
    views = {o.view: o.T_view for o in s.pool}
    ids = sorted(views)
    slot = {v: i for i, v in enumerate(ids)}
    pairs, covs, masks, off = [], [], [], 0
    focal = 0.5 * (cam.fx + cam.fy)
    use = inl.copy()
    if inl.sum() > sc.max_factors:
        use[:] = False
        use[s.rng.choice(np.flatnonzero(inl), sc.max_factors, replace=False)] = True
    for o, pp in zip(s.pool, p):
        m = inl[off:off + len(pp)]
        u = use[off:off + len(pp)]
        masks.append(m)
        off += len(pp)
        for a, b in zip(pp[u], o.q_cam[u]):
            pairs.append((slot[o.view], a, b))
            covs.append(pair_covariance(a, sc.sigma_px, focal, sc.sigma_depth_m))
    T_new, r = solve_pose_graph(T0, [views[v] for v in ids], pairs, covs, sc.robust, sc.robust_k)
    res_m = np.linalg.norm(P[inl] @ T_new[:3, :3].T + T_new[:3, 3] - Q[inl], axis=1)
    return Solution(T_new, inlier_masks=masks, pairs=n, ransac_inliers=int(inl.sum()), factors=len(pairs),
                    views=len(ids), median_residual_m=float(np.median(res_m)), factor_inliers=int((r < 3.0).sum()))


def pooled_ransac(P: np.ndarray, Q: np.ndarray, sizes: list, thresh: float, iterations: int, need: int, rng):
    """Rigid RANSAC on the pooled 3D pairs of several views (``sizes``: each view's pair count, in pool order):
    ``(T, inlier mask)``. When fewer than ``need`` pooled pairs agree, each view with ``need`` pairs or more is
    also sampled alone (minimal samples drawn across a pool of mostly wrong views rarely hit the one view that
    agrees with itself) and its pose is scored on the whole pool; the pose with the most pooled inliers wins,
    refitted on them."""
    T, inl = ransac_rigid(P, Q, thresh, iterations, rng)
    if inl.sum() >= need or len(sizes) < 2:
        return T, inl
    off = 0
    for n in sizes:
        if n >= need:
            T_v, m = ransac_rigid(P[off:off + n], Q[off:off + n], thresh, iterations, rng)
            if m.sum() >= 3:
                full = np.linalg.norm(P @ T_v[:3, :3].T + T_v[:3, 3] - Q, axis=1) < thresh
                if full.sum() > inl.sum():
                    T, inl = refit_rigid(P, Q, full, thresh)
        off += n
    return T, inl


def solve_2d(cfg: FineConfig, s: SolveInput) -> Solution:
    """PnP (pycolmap LO-RANSAC + refinement, the focal too when ``refine_focal``) on the pooled 2D-3D pairs."""
    uv = np.concatenate([o.uv_goal for o in s.pool])
    X = np.concatenate([o.X_world for o in s.pool])
    need = cfg.accept.min_inliers
    if len(uv) < need:
        return Solution(None, reason=f"too few matches: {len(uv)} verified 2D-3D pairs (need {need})",
                        pairs=len(uv))
    r = solve_pnp(uv, X, s.camera, cfg.solve.pnp_px, solver="colmap", refine_focal=s.refine_focal, seed=cfg.seed)
    if r is None or r.n_inliers < need:
        k = 0 if r is None else r.n_inliers
        return Solution(None, reason=f"absolute pose failed: {k} of {len(uv)} 2D-3D pairs agree (need {need})",
                        pairs=len(uv))
    inl = r.inliers
    err = reprojection_px(r.T_world_cam, r.camera, uv[inl], X[inl])
    masks, off = [], 0
    for o in s.pool:
        masks.append(inl[off:off + len(o.uv_goal)])
        off += len(o.uv_goal)
    return Solution(r.T_world_cam, camera=r.camera, inlier_masks=masks, pairs=len(uv), pnp_inliers=int(inl.sum()),
                    median_reprojection_px=float(np.median(err)))


# ---------------------------------------------------------------------------------------------- retry, bootstrap
@dataclass
class RetryResult:
    """``retry_views``'s output: the extra views (already in the pool), the last solution, how many were rendered."""

    views: list
    solution: Solution
    rendered: int


def retry_views(ctx: StepContext, goal: Goal, s: SolveInput) -> RetryResult:
    """Render further views around ``s.T`` one at a time (first ``s.T`` itself with its view widened by
    ``retry.margin_deg``, then :func:`retry_viewpoints`), each pooled with the rest (``s.pool`` grows), until the
    pool gives a pose."""
    rc = ctx.config.retry
    more = [(V, None) for V in retry_viewpoints(s.T, rc.offset_m, ctx.config.matching.orbit_radius_m, rc.turn_deg)]
    wide = wide_camera(goal.camera, rc.margin_deg)
    if wide is not None:        # first the start itself, seeing further to every side
        more.insert(0, (s.T, wide))
    added, sol, n = [], None, 0
    for V, cam in more:
        obs = observe(ctx, goal, [V], len(s.pool), cam)
        n += 1
        for o in obs:
            o.render_rgb = None
        s.pool.extend(obs)
        added.extend(obs)
        sol = solve(ctx, s)
        if sol.T is not None:
            break
    return RetryResult(added, sol, n)


def bootstrap_pnp(cfg: FineConfig, camera: Camera, pool: list):
    """A start from PnP on the pooled 2D-3D pairs (a pixel gate, tolerant of a wide baseline where the 3D pairs'
    RANSAC finds no pose): ``(T or None, inliers)``; None below ``accept.min_inliers`` inliers."""
    uv = np.concatenate([o.uv_goal for o in pool])
    X = np.concatenate([o.X_world for o in pool])
    need = cfg.accept.min_inliers
    r = (solve_pnp(uv, X, camera, cfg.solve.pnp_px, solver="colmap", refine_focal=False, seed=cfg.seed)
         if len(uv) >= need else None)
    n = 0 if r is None else r.n_inliers
    return (r.T_world_cam if n >= need else None), n


# ---------------------------------------------------------------------------------------------- dense, verify, polish
@dataclass
class DenseInput:
    """``dense_refine``'s input: the matching pose, the goal, and the last iteration's views and solution (whose
    inlier pairs join the ICP as point-to-point terms)."""

    T: np.ndarray
    goal: Goal
    views: list
    solution: Solution


def dense_refine(ctx: StepContext, d: DenseInput) -> DenseResult:
    """Point-to-plane ICP of the goal depth against the map's disc centres (+ the matched pairs) from the matching
    pose, in rounds (the map resampled when the pose moved over 3 cm); judged by :func:`dense_verdict`."""
    from iglnav_geo.localize.icp import goal_cloud, icp_to_map, map_points

    ic, cam, depth = ctx.config.icp, d.goal.camera, d.goal.depth
    t0 = time.perf_counter()
    P = goal_cloud(depth, cam, ic.stride)
    pair_P = pair_Q = None
    masks = d.solution.inlier_masks
    if masks is not None and ic.pair_weight > 0:
        # the last step's pooled inlier pairs (its masks cover every view in the pool, the last ones are this
        # iteration's)
        ms = masks[-len(d.views):]
        pp = [cam.backproject(x.uv_goal, x.z_goal)[m] for x, m in zip(d.views, ms)]
        qq = [x.X_world[m] for x, m in zip(d.views, ms)]
        if pp:
            pair_P, pair_Q = np.concatenate(pp), np.concatenate(qq)
    T_icp, rounds = np.asarray(d.T, np.float64), []
    M = N = None
    T_sampled = T_icp
    for _ in range(max(1, ic.rounds)):
        if M is None or se3.pose_error(T_icp, T_sampled)[0] > 0.03:
            # samples a little beyond the view: one set serves the next rounds unless the pose moved far
            M, N = map_points(ctx.gaussians, T_icp, cam, ic.dense_points, margin_px=-0.05 * cam.width,
                              seed=ctx.config.seed)
            T_sampled = T_icp
        T_prev = T_icp
        T_icp, inf = icp_to_map(depth, cam, M, N, T_icp, iterations=ic.iterations, sigma_m=ic.sigma_m,
                                max_dist_m=tuple(ic.max_dist_m), pair_P=pair_P, pair_Q=pair_Q,
                                pair_weight=ic.pair_weight, pair_sigma_m=ic.pair_sigma_m)
        inf["moved_m"], mr = se3.pose_error(T_icp, T_prev)
        inf["moved_deg"] = math.degrees(mr)
        rounds.append(inf)
        if inf.get("failed") or inf["moved_m"] < ic.rerender_m:
            break
    return dense_verdict(ctx.config, d.T, T_icp, rounds, len(P), pair_P, pair_Q, t0)


def dense_verdict(cfg: FineConfig, T: np.ndarray, T_icp: np.ndarray, rounds: list, n_points: int, pair_P, pair_Q,
                  t0: float) -> DenseResult:
    """Keep the ICP pose only when enough of the map agrees with the goal depth (``icp.min_overlap``), it stays
    within ``icp.max_move_*`` of the matching pose and the matched pairs still agree with it. A far move or
    disagreeing pairs put the matching pose itself in doubt (``disagrees``); too little overlap or too few
    correspondences only leave the dense stage without a say."""
    ic = cfg.icp
    dt, dr = se3.pose_error(T_icp, T)
    last = rounds[-1]
    has_pairs = pair_P is not None and len(pair_P)
    pair_res = (float(np.median(np.linalg.norm(pair_P @ T_icp[:3, :3].T + T_icp[:3, 3] - pair_Q, axis=1)))
                if has_pairs else float("nan"))
    moved_far = dt > ic.max_move_m or math.degrees(dr) > ic.max_move_deg
    reason = ""
    if last.get("failed"):
        reason = last["failed"]
    elif last.get("inlier_fraction", 0.0) < ic.min_overlap:
        reason = f"overlap {last.get('inlier_fraction', 0.0):.2f} below {ic.min_overlap}"
    elif moved_far:
        reason = f"moved {100 * dt:.1f} cm / {math.degrees(dr):.2f} deg from the matching pose"
    elif has_pairs and pair_res > ic.max_pair_residual_m:
        reason = (f"the matched pairs disagree with the dense pose: median residual {100 * pair_res:.1f} cm "
                  f"above {100 * ic.max_pair_residual_m:.1f} cm")
    kept = not reason
    # a dense pose that ran far from the matching pose puts it in doubt whatever its overlap
    disagrees = bool(reason) and not last.get("failed") and (
        last.get("inlier_fraction", 0.0) >= ic.min_overlap or moved_far)
    return DenseResult(T_icp if kept else T, kept, reason, disagrees, rounds, dt, math.degrees(dr), pair_res,
                       int(n_points), 0 if pair_P is None else int(len(pair_P)), time.perf_counter() - t0, T_icp)


def verify(ctx: StepContext, goal: Goal, T: np.ndarray) -> VerifyResult:
    """One more render at the final pose: its fresh matches, lifted to 3D pairs, must agree with the pose (at
    least ``accept.min_inliers`` and ``accept.verify_fraction`` of them within ``solve.ransac_m``)."""
    cfg = ctx.config
    t0 = time.perf_counter()
    o = observe(ctx, goal, [T])[0]
    P = goal.camera.backproject(o.uv_goal, o.z_goal)
    r = np.linalg.norm(P @ T[:3, :3].T + T[:3, 3] - o.X_world, axis=1)
    n_in = int((r < cfg.solve.ransac_m).sum())
    frac = n_in / max(1, len(r))
    ok = not (n_in < cfg.accept.min_inliers or frac < cfg.accept.verify_fraction)
    reason = "" if ok else (f"verification render: {n_in} of {len(r)} fresh 3D pairs within "
                            f"{100 * cfg.solve.ransac_m:.0f} cm of the final pose (need {cfg.accept.min_inliers} "
                            f"and {100 * cfg.accept.verify_fraction:.0f}%)")
    return VerifyResult(ok, reason, int(len(r)), n_in, frac, float(np.median(r)) if len(r) else None,
                        time.perf_counter() - t0)


def polish(ctx: StepContext, goal: Goal, T: np.ndarray) -> PolishResult:
    """Photometric + depth descent from ``T``; kept only when it lowers the truncated mean point-pair residual
    (reprojection error without goal depth) of fresh matches rendered at the polished pose."""
    from iglnav_geo.localize.views import viewpoints_around
    from iglnav_geo.render import pose_refine_photometric

    cfg, cam = ctx.config, goal.camera
    T_p, _ = pose_refine_photometric(ctx.gaussians, cam, T, goal.rgb, goal.depth)
    views = viewpoints_around(T_p, cfg.matching.n_viewpoints, cfg.matching.viewpoint_offset_m,
                              cfg.matching.orbit_radius_m)
    obs = observe(ctx, goal, views)
    if goal.depth is not None:
        P = np.concatenate([cam.backproject(o.uv_goal, o.z_goal) for o in obs])
        Q = np.concatenate([o.X_world for o in obs])

        def err(Tc):
            r = np.linalg.norm(P @ Tc[:3, :3].T + Tc[:3, 3] - Q, axis=1)
            return float(np.mean(np.minimum(r, cfg.solve.ransac_m)))   # truncated: outliers count the cap
    else:
        uv = np.concatenate([o.uv_goal for o in obs])
        X = np.concatenate([o.X_world for o in obs])

        def err(Tc):
            return float(np.mean(np.minimum(reprojection_px(Tc, cam, uv, X), cfg.solve.pnp_px)))
    if not len(obs) or sum(len(o.uv_goal) for o in obs) < cfg.accept.min_inliers:
        return PolishResult(T, False, reason="too few matches at the polished pose")
    before, after = err(T), err(T_p)
    kept = after < before
    return PolishResult(T_p if kept else T, bool(kept), error_before=before, error_after=after,
                        moved_m=se3.pose_error(T_p, T)[0])


# ---------------------------------------------------------------------------------------------- accept
def fresh_agree(cfg: FineConfig, rec: IterationRecord) -> bool:
    """The last iteration's own render supports the pose: at least ``accept.min_inliers`` of its pairs are
    inliers (true when not counted)."""
    return (math.inf if rec.fresh_inliers is None else rec.fresh_inliers) >= cfg.accept.min_inliers


def accept(cfg: FineConfig, rec: IterationRecord) -> tuple[str, str]:
    """``("localized", "")`` or ``("not_localized", why)`` for the last iteration's pose: its own render must
    confirm it, and its residual be under ``accept.max_residual_m`` (``max_reprojection_px`` without depth)."""
    ac = cfg.accept
    if not fresh_agree(cfg, rec):
        # the pose came from earlier renders and the render at it does not confirm it
        return "not_localized", (f"the render at the final pose does not confirm it: {rec.fresh_inliers} of "
                                 f"its pairs agree (need {ac.min_inliers})")
    if rec.mode == "3d-3d":
        if rec.median_residual_m > ac.max_residual_m:
            return "not_localized", (f"median point-pair residual {100 * rec.median_residual_m:.1f} cm "
                                     f"above {100 * ac.max_residual_m:.1f} cm")
    elif rec.median_reprojection_px > ac.max_reprojection_px:
        return "not_localized", (f"median reprojection error {rec.median_reprojection_px:.1f} px above "
                                 f"{ac.max_reprojection_px:.1f} px")
    return "localized", ""


def confidence(cfg: FineConfig, rec: IterationRecord) -> float:
    """In (0, 1): grows with the inlier count (half at 2 x min_inliers), falls with the residual."""
    ac = cfg.accept
    n = rec.ransac_inliers if rec.ransac_inliers is not None else (rec.pnp_inliers or 0)
    c = n / (n + 2.0 * ac.min_inliers)
    if rec.mode == "3d-3d":
        c *= math.exp(-(rec.median_residual_m / ac.max_residual_m) ** 2)
    else:
        c *= math.exp(-(rec.median_reprojection_px / ac.max_reprojection_px) ** 2)
    return float(c)

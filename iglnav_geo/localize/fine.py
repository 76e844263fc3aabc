"""Fine goal localization: the goal photo's 6-DoF pose from matches with views rendered from the Gaussian map.

The loop (IGL-Nav Sec. 3.3, "matching-constrained optimisation"), from an initial pose ``T``; each step is a
function of :mod:`iglnav_geo.localize.fine_steps` with a typed input and output:
  1. ``match``: render colour + depth from the map at ``T`` and at ``matching.n_viewpoints - 1`` viewpoints around
     it, all with the goal camera's intrinsics, and match the goal photo with each render
     (:mod:`iglnav_geo.localize.matching`);
  2. ``lift``: with goal depth each match becomes a 3D pair (goal pixel + goal depth in the goal camera, rendered
     pixel + rendered depth in the world); without goal depth a 2D-3D pair;
  3. ``solve``: with goal depth a rigid RANSAC on the 3D pairs, then a GTSAM graph of the goal pose and the
     rendered viewpoints with one robust point-pair factor per pair (:mod:`iglnav_geo.localize.pose_graph`);
     without goal depth PnP (:func:`iglnav_geo.localize.pnp.solve_pnp`, LO-RANSAC + refinement), the focal length
     estimated and refined too when the goal camera is unknown;
  4. ``retry_views``: when the first render gives too few consistent pairs, up to nine more views are rendered one
     at a time and pooled until the pool agrees on a pose (each view also sampled alone): the start itself with its
     view widened, then eight around it; with goal depth and still no pose, ``bootstrap_pnp`` (PnP on the same
     matches) gives the next start, or else ``bootstrap_geometry`` (the goal depth registered to the map's surface
     around the start, :mod:`iglnav_geo.localize.global_reg`);
  5. re-render at the new estimate and repeat until the pose moves less than ``converge.converge_m`` /
     ``converge_deg``, or (with goal depth) hand over to the dense stage (``converge.handoff_*``);
  6. ``dense_refine``: point-to-plane ICP of the goal's depth against the map's disc centres and normals, with the
     matched 3D pairs as point-to-point terms (:mod:`iglnav_geo.localize.icp`); kept only when it agrees with the
     map and the pairs; when it moves far from the matching pose or the pairs disagree with it, the matching loop
     runs again from the dense pose (``rematch_iterations``, once) and the same gates decide; the goal is not
     localized when they fail there (a dense stage that then stays within ``icp.max_move_*`` and disagrees only
     by the pairs' residual leaves the twice-found matching pose standing: ``rematch_keeps_matching``);
  7. ``verify`` (``accept.verify``): one more render at the final pose must confirm it;
  8. ``polish`` (``polish``): photometric + depth descent through the differentiable renderer, kept only where it
     lowers the match error at a fresh render.
Rendered depth is shifted by its measured offset from the disc centres (``matching.depth_bias``: opaque
overlapping discs render the nearest layer).

Failure is an answer: too few verified pairs, no convergence, or a large residual give ``status="not_localized"``
with the reason; the pose is then the best guess and ``confidence`` is 0.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from iglnav_geo.errors import DataError
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.localize import fine_steps as steps
from iglnav_geo.localize.fine_config import FINE_MATCHER_DEFAULTS, FineConfig  # noqa: F401 (public here)
from iglnav_geo.localize.fine_steps import Goal, IterationRecord, SolveInput, StepContext, View
from iglnav_geo.localize.pnp import absolute_pose, reprojection_px  # noqa: F401 (public here)
from iglnav_geo.localize.pose_graph import (irls_pose, pair_covariance, point_pair_error,  # noqa: F401
                                            point_pair_factor, ransac_rigid, robust_weights, solve_pose_graph)
from iglnav_geo.localize.types import FineResult, GoalImage
from iglnav_geo.localize.views import (as_render_gaussians, check_goal, goal_camera, render_depth_bias,  # noqa: F401
                                       render_view, resize_goal, retry_viewpoints, sample_depth, viewpoints_around,
                                       wide_camera)


@dataclass
class LastIteration:
    """The last matching iteration's own views, its solution, and where its views start in the pool."""

    views: list
    solution: steps.Solution
    offset: int


@dataclass
class LoopState:
    """The matching loop's state between iterations."""

    T: np.ndarray
    goal: Goal                        # the goal at the matched scale, with the current camera
    refine_focal: bool
    pool: list = field(default_factory=list)      # every render so far (since the last bootstrap): one graph
    iterations: list = field(default_factory=list)
    first_it: int = 0
    retried: bool = False
    weak: bool = False
    last: Optional[LastIteration] = None
    status: str = "not_localized"
    reason: str = ""
    dense_pose: Optional[np.ndarray] = None       # the dense stage's pose where it disagreed with the matching one
    rematched: bool = False


class FineLocalizer:
    """``FineLocalizer(gaussians, config).localize(goal, T_init) -> FineResult`` (see the module docstring)."""

    def __init__(self, gaussians, config: Optional[FineConfig] = None):
        from iglnav_geo.localize.matching import make_matcher

        self.config = (config or FineConfig()).validate()
        self.g = as_render_gaussians(gaussians)
        if len(self.g.means) == 0:
            raise DataError("the map has no Gaussians", "FineLocalizer", "a map with Gaussians")
        opts = {**FINE_MATCHER_DEFAULTS.get(self.config.matcher, {}), **self.config.matcher_options}
        self.matcher = make_matcher(self.config.matcher, seed=self.config.seed, **opts)

    def localize(self, goal: GoalImage, T_init: np.ndarray) -> FineResult:
        cfg = self.config
        t_start = time.perf_counter()
        rgb = check_goal(goal)
        T = se3.validate_pose(np.asarray(T_init, np.float64), "T_init")
        cam_full, known = goal_camera(goal, cfg.default_hfov_deg)
        depth = None if goal.depth is None else np.asarray(goal.depth, np.float32)
        scale = min(1.0, cfg.matching.match_width / rgb.shape[1])
        rgb_s, depth_s, cam = resize_goal(rgb, depth, cam_full, scale)
        g = self.g
        if cfg.matching.cull_margin is not None:
            from iglnav_geo.render.refine import cull_to_view

            g = cull_to_view(g, cam, T, float(cfg.matching.cull_margin))
        ctx = StepContext(g, self.matcher, cfg)
        info: dict = {"config": cfg.to_dict(), "camera_known": known, "goal_depth": depth is not None}
        st = LoopState(T, Goal(rgb_s, depth_s, cam), refine_focal=not known)
        rng = np.random.default_rng(cfg.seed)
        use_icp = cfg.icp.enabled and depth_s is not None
        for it in range(cfg.max_iterations):
            if self._iteration(ctx, st, it, rng, use_icp, known, info) == "stop":
                break
        else:
            d = st.iterations[-1]
            st.reason = (f"did not converge in {cfg.max_iterations} iterations (last step "
                         f"{100 * _or_nan(d.step_m):.1f} cm, {_or_nan(d.step_deg):.2f} deg)")
        self._finish(ctx, st, use_icp, info)
        if st.dense_pose is not None and cfg.rematch_iterations > 0:
            self._rematch(ctx, st, rng, use_icp, known, info)
        cam = st.goal.camera
        cam_out = cam if scale == 1.0 else cam.resized(cam_full.width, cam_full.height)
        conf = steps.confidence(cfg, st.iterations[-1]) if st.status == "localized" else 0.0
        info["camera"] = cam_out.to_dict()
        if st.last is not None and st.last.views[0].render_rgb is not None:
            o = st.last.views[0]
            masks = st.last.solution.inlier_masks
            info["last_render"] = {"rgb": o.render_rgb, "uv_goal": o.uv_goal, "uv_render": o.uv_render,
                                   "inliers": None if masks is None else masks[st.last.offset], "scale": scale}
        return FineResult(st.status, st.T, conf, st.reason, st.iterations, time.perf_counter() - t_start, info)

    # ------------------------------------------------------------------ one matching iteration
    def _iteration(self, ctx: StepContext, st: LoopState, it: int, rng, use_icp: bool, known: bool,
                   info: dict) -> str:
        """match + lift + solve (+ retry views, bootstrap) at the current estimate; "stop" ends the loop."""
        cfg = self.config
        t0 = time.perf_counter()
        # unknown focal: 2D-3D until the focal settles, then 3D pairs if the goal has depth
        use_depth = st.goal.depth is not None and not st.refine_focal
        views = viewpoints_around(st.T, cfg.matching.n_viewpoints, cfg.matching.viewpoint_offset_m,
                                  cfg.matching.orbit_radius_m)
        obs = steps.observe(ctx, st.goal, views, len(st.pool))
        st.pool.extend(obs)   # every render so far is an exact view of the map: all of them form one graph
        if it == 0:
            self._first_matches(obs, st.goal.camera, known, info)
        rec = IterationRecord(it, "3d-3d" if use_depth else "2d-3d")
        rec.add(obs)
        s = SolveInput(st.T, st.goal.camera, st.pool, use_depth, st.refine_focal, it, rng)
        sol = steps.solve(ctx, s)
        if sol.T is None and it == st.first_it and cfg.retry.offset_m > 0:
            rr = steps.retry_views(ctx, st.goal, s)     # the start may be far off
            obs = obs + rr.views
            rec.add(rr.views)
            sol = rr.solution
            rec.retry_views = rr.rendered
            st.retried = True
        if sol.T is None and it == 0 and use_depth and it + 1 < cfg.max_iterations:
            T_b = self._bootstrap(ctx, st, rec)
            if T_b is not None:
                dt, dr = se3.pose_error(T_b, st.T)
                rec.take(sol)
                rec.step_m, rec.step_deg = dt, math.degrees(dr)
                rec.seconds = time.perf_counter() - t0
                st.iterations.append(rec)
                st.T, st.pool, st.first_it = T_b, [], it + 1   # the next renders alone form the graph
                return "next"
        rec.take(sol)
        if sol.inlier_masks is not None:
            rec.fresh_inliers = int(sum(m.sum() for m in sol.inlier_masks[-len(obs):]))
        rec.seconds = time.perf_counter() - t0
        st.iterations.append(rec)
        st.last = LastIteration(obs, sol, len(st.pool) - len(obs))
        if sol.T is None:
            st.reason = sol.reason
            return "stop"
        return self._converged(st, rec, sol, it, use_depth, use_icp)

    def _rematch(self, ctx: StepContext, st: LoopState, rng, use_icp: bool, known: bool, info: dict) -> None:
        """The dense stage moved far from the matching pose: two independent cues disagree, so renders at the
        dense pose decide. Up to ``rematch_iterations`` matching iterations from it (a fresh pool, no retry views),
        then the same accept -> dense -> verify chain; once per goal."""
        info["rematch"] = {"from_reason": st.reason, "first_dense": info.get("icp")}
        st.T, st.pool, st.first_it, st.rematched = st.dense_pose, [], -1, True
        st.dense_pose, st.status, st.reason, st.weak = None, "not_localized", "", True
        n0 = len(st.iterations)
        for it in range(n0, n0 + self.config.rematch_iterations):
            if self._iteration(ctx, st, it, rng, use_icp, known, info) == "stop":
                break
        else:
            st.reason = f"did not converge in {self.config.rematch_iterations} iterations from the dense pose"
        self._finish(ctx, st, use_icp, info)
        info["rematch"]["status"] = st.status

    def _bootstrap(self, ctx: StepContext, st: LoopState, rec: IterationRecord) -> Optional[np.ndarray]:
        """No rigid pose at the first iteration (goal depth): the next start from PnP on the same matches
        (``solve.bootstrap_pnp``), else from the goal depth registered to the map's surface around the start
        (``solve.bootstrap_geometry``); None when neither gives one."""
        cfg = self.config
        if cfg.solve.bootstrap_pnp:
            T_b, rec.bootstrap_pnp_inliers = steps.bootstrap_pnp(cfg, st.goal.camera, st.pool)
            if T_b is not None:
                rec.bootstrap = "pnp"
                return T_b
        if cfg.solve.bootstrap_geometry:
            from iglnav_geo.localize.global_reg import geometry_start

            gs = geometry_start(ctx.gaussians, st.goal.depth, st.goal.camera, st.T, seed=cfg.seed)
            rec.bootstrap_geometry_fitness = gs.fitness
            if gs.T is not None:
                rec.bootstrap = "geometry"
                return gs.T
        return None

    def _converged(self, st: LoopState, rec: IterationRecord, sol: steps.Solution, it: int, use_depth: bool,
                   use_icp: bool) -> str:
        """Take the new pose; "stop" (localized) when it converged or may hand over to the dense stage."""
        cc = self.config.converge
        dt, dr = se3.pose_error(sol.T, st.T)
        deg = math.degrees(dr)
        rec.step_m, rec.step_deg = dt, deg
        # a pose from the retry views or from few pairs: one more matching iteration at it before the dense stage
        n_r = math.inf if rec.ransac_inliers is None else rec.ransac_inliers
        st.weak = st.weak or st.retried or n_r < cc.handoff_min_inliers
        st.T = sol.T
        if not use_depth and st.refine_focal:
            st.goal = dataclasses.replace(st.goal, camera=sol.camera)
            rec.focal_px = sol.camera.fx
            if dt < cc.converge_m * 5 and deg < cc.converge_deg * 5:
                st.refine_focal = False          # focal settled: keep it fixed from now on
                if st.goal.depth is not None:
                    return "next"                # switch to 3D pairs: not converged yet in that mode
        done = dt < cc.converge_m and deg < cc.converge_deg and not st.refine_focal
        # 2D-3D: the pooled PnP wanders by a few mm between renders
        done = done or (not use_depth and not st.refine_focal and it >= 2 and dt < cc.converge_2d_m
                        and deg < cc.converge_2d_deg)
        # close enough for the dense stage
        done = done or (use_icp and use_depth and ((dt < cc.handoff_m and deg < cc.handoff_deg and it >= 1)
                                                   or (cc.handoff_after > 0 and it + 1 >= cc.handoff_after + st.weak)))
        if done:
            st.status = "localized"
            return "stop"
        return "next"

    def _first_matches(self, obs: list, cam: Camera, known: bool, info: dict) -> None:
        """The first iteration's matches (kept in ``info``) and the baseline: PnP on them, no re-rendering."""
        uv = np.concatenate([o.uv_goal for o in obs])
        X = np.concatenate([o.X_world for o in obs])
        info["first_matches"] = {"uv_goal": uv, "X_world": X, "camera": cam.to_dict()}
        if not self.config.baseline:
            return
        t0 = time.perf_counter()
        out = absolute_pose(uv, X, cam, self.config.solve.pnp_px, not known, self.config.seed)
        ok = out is not None and out[2].sum() >= self.config.accept.min_inliers
        info["baseline"] = {"status": "localized" if ok else "not_localized",
                            "T_world_cam": None if out is None else out[0].tolist(),
                            "inliers": 0 if out is None else int(out[2].sum()), "pairs": int(len(uv)),
                            "seconds": time.perf_counter() - t0}

    # ------------------------------------------------------------------ after the loop
    def _finish(self, ctx: StepContext, st: LoopState, use_icp: bool, info: dict) -> None:
        """accept (+ rescue) -> dense_refine -> verify -> polish, on the loop's answer."""
        cfg = self.config
        rescue = ""
        last_rec = st.iterations[-1] if st.iterations else None
        if st.status == "localized":
            st.status, st.reason = steps.accept(cfg, last_rec)
            if (st.status != "localized" and use_icp and last_rec.mode == "3d-3d" and steps.fresh_agree(cfg, last_rec)
                    and last_rec.median_residual_m <= cfg.accept.rescue_residual_m):
                # a residual a little above the bound: the dense stage (goal depth against the map, independent
                # of the matches) decides; it must keep its pose and fit the map tightly
                st.status, rescue = "localized", st.reason
        if st.status == "localized" and use_icp and last_rec.mode == "3d-3d":
            info["T_matching"] = np.asarray(st.T, np.float64).tolist()
            d = steps.dense_refine(ctx, steps.DenseInput(st.T, st.goal, st.last.views, st.last.solution))
            st.T = d.T
            info["icp"] = d.to_dict()
            if not d.kept and d.disagrees and not rescue and self._matching_stands(st, d):
                info["dense_overruled"] = d.reason      # the matching pose, found twice, is the answer
            elif not d.kept and d.disagrees:
                st.status, st.reason = "not_localized", f"the dense stage disagrees with the matching pose: {d.reason}"
                if not st.rematched:
                    st.dense_pose = d.T_dense
            elif rescue:
                self._rescue(d, rescue, st, info)
        if st.status == "localized" and use_icp and cfg.accept.verify:
            v = steps.verify(ctx, st.goal, st.T)
            info["verify"] = v.to_dict()
            st.status, st.reason = ("localized", "") if v.ok else ("not_localized", v.reason)
        if st.status == "localized" and cfg.polish:
            p = steps.polish(ctx, st.goal, st.T)
            info["polish"] = p.to_dict()
            st.T = p.T

    def _matching_stands(self, st: LoopState, d: steps.DenseResult) -> bool:
        """After the rematch (the matching loop run again from the dense pose and converged, its gates passed),
        a dense stage that still disagrees only through the pairs' residual at its pose, within
        ``icp.max_move_*`` of the matching pose, leaves the matching pose standing
        (``rematch_keeps_matching``)."""
        ic = self.config.icp
        return bool(self.config.rematch_keeps_matching and st.rematched and d.moved_m <= ic.max_move_m
                    and d.moved_deg <= ic.max_move_deg and d.pair_median_residual_m > ic.max_pair_residual_m)

    def _rescue(self, d: steps.DenseResult, rescue: str, st: LoopState, info: dict) -> None:
        """A pose let through on a residual a little above the bound stays localized only when the dense stage
        kept its pose with a tight map fit (``accept.rescue_dense_residual_m``, ``rescue_min_overlap``)."""
        ac = self.config.accept
        lr = d.rounds[-1] if d.rounds else {}
        fit = lr.get("median_residual_m", math.inf)
        frac = lr.get("inlier_fraction", 0.0)
        info["rescue"] = {"reason": rescue, "dense_median_residual_m": fit, "dense_inlier_fraction": frac}
        if not (d.kept and fit <= ac.rescue_dense_residual_m and frac >= ac.rescue_min_overlap):
            st.status, st.reason = "not_localized", (f"{rescue}; the dense stage does not confirm the pose (kept "
                                                     f"{d.kept}, map fit {100 * fit:.2f} cm, overlap {frac:.2f})")
        else:
            info["rescue"]["accepted"] = True


def _or_nan(v) -> float:
    return float("nan") if v is None else v


# the localizer, and the helpers its callers (the stopper, the navigator, the pictures) import from here
__all__ = ["FineConfig", "FineLocalizer", "FINE_MATCHER_DEFAULTS", "View", "absolute_pose", "reprojection_px",
           "irls_pose", "pair_covariance", "point_pair_error", "point_pair_factor", "ransac_rigid", "robust_weights",
           "solve_pose_graph", "as_render_gaussians", "check_goal", "goal_camera", "render_depth_bias", "render_view",
           "resize_goal", "retry_viewpoints", "sample_depth", "viewpoints_around", "wide_camera"]

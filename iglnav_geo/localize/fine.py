"""Fine goal localization: the goal photo's 6-DoF pose from matches with views rendered from the Gaussian map.

The loop (IGL-Nav Sec. 3.3, "matching-constrained optimisation"), from an initial pose ``T``:
  1. render colour + depth from the map at ``T`` and at ``n_viewpoints - 1`` viewpoints around it, all with the
     goal camera's intrinsics (:func:`render_view`);
  2. match the goal photo with each render (:mod:`iglnav_geo.localize.matching`);
  3. lift each match: with goal depth to a 3D pair (goal pixel + goal depth in the goal camera, rendered pixel +
     rendered depth in the world); without goal depth to a 2D-3D pair;
  4. with goal depth: a rigid RANSAC on the 3D pairs, then a GTSAM graph: the goal pose ``X`` and one pose per
     rendered viewpoint ``V_k`` (tight priors: a render's pose is exact), one robust (Huber / Cauchy)
     :func:`point_pair_factor` per pair between ``X`` and its ``V_k``, solved by Levenberg-Marquardt;
     without goal depth: pycolmap absolute pose (LO-RANSAC + refinement) on the 2D-3D pairs, the focal length
     estimated and refined too when the goal camera is unknown;
  5. re-render at the new estimate and repeat until the pose moves less than ``converge_m`` / ``converge_deg``.
With goal depth, a dense last stage (``icp``, after ``icp_after`` matching iterations or once the step is under
``icp_handoff_*``): point-to-plane ICP of the goal's depth against the map's disc centres and normals, with the
matched 3D pairs as point-to-point terms (:mod:`iglnav_geo.localize.icp`); kept only when it agrees with the map
and the pairs; when it moves far from the matching pose or the pairs disagree with it, the goal is not localized.
A pose from few consistent pairs (``handoff_min_inliers``) or from the retry views gets one more matching iteration
before the dense stage. Rendered depth is shifted by its measured offset from the disc centres (``depth_bias``:
opaque overlapping discs render the nearest layer, 1.1-1.3 cm in front on 7-Scenes maps). When the first render
gives too few consistent pairs, up to seven more views are rendered one at a time and pooled until the pool agrees
on a pose: the start itself with its view widened (``retry_margin_deg``), then six around it (``retry_offset_m``).
Optional last step (``polish``): photometric + depth descent through the differentiable renderer
(:func:`iglnav_geo.render.pose_refine_photometric`), kept only where it lowers the match error at a fresh render.

Failure is an answer: too few verified pairs, no convergence, or a large residual give ``status="not_localized"``
with the reason; the pose is then the best guess and ``confidence`` is 0.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Optional

import numpy as np

from iglnav_geo.errors import CameraError, ConfigError, DataError
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.localize.types import FineResult, GoalImage


# the fine stage's matcher settings, under FineConfig.matcher_options (the stopper keeps the matchers' own defaults):
# on the tuning segment (7-Scenes 0..299, starts 0.5 m / 20 deg off) a ratio of 0.9 and 6000 FAST-5 keypoints gave
# 29 pairs consistent with the true pose at the first render (median; 12 with 0.8 / 3000 / FAST-10), and 14 of 15
# first renders a rigid consensus of 15 (8 before), so the six retry renders are rarely needed
FINE_MATCHER_DEFAULTS = {"orb": {"ratio": 0.9, "n_features": 6000, "fast_threshold": 5}}


@dataclass
class FineConfig:
    matcher: str = "orb"              # "orb" | "sift" (ORB: more inliers on 7-Scenes renders, see the README)
    matcher_options: dict = field(default_factory=dict)  # over FINE_MATCHER_DEFAULTS[matcher]
    match_width: int = 320            # render and match at most this wide (pixels; the goal photo is scaled down):
    #                                   on 7-Scenes 320 (of 640) gave more inliers than 640: 3 of 5 vs 2 of 5 goals
    #                                   localized, at half the time
    max_iterations: int = 8
    n_viewpoints: int = 1             # renders per iteration: the estimate and n-1 around it (one pose graph);
    #                                   1 + the retry views below when the first one is not enough: on 7-Scenes
    #                                   (tuning segment) as accurate as 3, at a third of the renders
    viewpoint_offset_m: float = 0.15  # sideways offset of the extra viewpoints, turned to look at the same point
    orbit_radius_m: float = 2.0       # ... this far ahead of the camera
    robust: str = "huber"             # "huber" | "cauchy": the point-pair factors' M-estimator
    robust_k: float = 1.345           # its threshold, in sigmas
    sigma_px: float = 1.5             # point-pair noise across the goal pixel's ray (pixels) ...
    sigma_depth_m: float = 0.02       # ... and along it (metres: goal depth noise + rendered depth error)
    ransac_m: float = 0.05            # rigid RANSAC inlier distance on the 3D pairs (metres)
    ransac_iterations: int = 300
    max_factors: int = 400            # at most this many point pairs in the graph (a seeded random subset of the
    #                                   RANSAC inliers; GTSAM's Python factors cost ~50 us each per evaluation)
    pnp_px: float = 4.0               # pycolmap absolute pose inlier threshold (pixels, at the matched scale)
    min_inliers: int = 15             # fewer verified pairs: not localized
    converge_m: float = 0.003         # the loop stops when the pose moves less than this ...
    converge_deg: float = 0.15        # ... and this
    converge_2d_m: float = 0.01       # without goal depth (2D-3D) it also stops, from the third iteration on, when
    converge_2d_deg: float = 0.5      # the step is under these (on the tuning segment it wandered ~1 cm / 0.3 deg
    #                                   between renders without settling under converge_m)
    max_residual_m: float = 0.03      # median point-pair residual above this at the end: not localized
    max_reprojection_px: float = 3.0  # (without goal depth) median reprojection error above this: not localized
    max_depth_jump_m: float = 0.05    # a lifted pixel's 3x3 neighbourhood must agree in depth within this
    min_alpha: float = 0.5            # rendered pixels covered less than this are not matched
    cull_margin: Optional[float] = 0.6  # render only Gaussians inside the view at T_init widened by this (rad)
    default_hfov_deg: float = 60.0    # goal camera unknown and no hint: start from this field of view
    polish: bool = False              # photometric + depth polish at the end, kept only when it lowers the error
    baseline: bool = True             # also run pycolmap absolute pose on the first matches (no re-rendering)
    icp: bool = True                  # with goal depth: a dense last stage, point-to-plane ICP of the goal's depth
    #                                   cloud against the rendered depth (+ the matched 3D pairs), see localize/icp.py
    icp_handoff_m: float = 0.02       # with icp: the matching loop hands over once its step is below this ...
    icp_handoff_deg: float = 1.0      # ... and this (the dense stage converges from there)
    icp_after: int = 1                # with icp: hand over after this many matching iterations whatever the step (0: off)
    handoff_min_inliers: int = 30     # ... and one more when the pose came from the retry views or from fewer
    #                                   consistent pairs than this
    icp_iterations: int = 12
    icp_stride: int = 2               # every icp_stride-th goal pixel (at the matched scale) is an ICP point
    icp_sigma_m: float = 0.01         # Huber threshold of the point-to-plane residual
    icp_max_dist_m: tuple = (0.10, 0.015)  # association gate, shrinking from the first to the last iteration
    icp_pair_weight: float = 1.0      # weight of the matched 3D pairs (point-to-point, sigma icp_pair_sigma_m)
    icp_pair_sigma_m: float = 0.02
    icp_colour_weight: float = 0.0    # weight of the colour term (goal intensity vs the render's; 0: off)
    icp_colour_sigma: float = 0.05
    icp_rounds: int = 2               # re-render at the ICP pose and run it again while it moved more than ...
    icp_rerender_m: float = 0.005     # ... this
    icp_min_overlap: float = 0.2      # fewer goal points associated within the gate: keep the matching pose
    icp_max_move_m: float = 0.15      # the ICP pose further than this from the matching pose: keep the matching pose
    icp_max_move_deg: float = 6.0
    verify: bool = False              # with the dense stage: one more render at the final pose, whose fresh 3D
    #                                   (off: on the tuning segment it rejected 2 good poses and passed a 20 cm one)
    verify_fraction: float = 0.5      # pairs must agree with it (this fraction within ransac_m): not_localized else
    icp_max_pair_residual_m: float = 0.05  # the matched pairs' median distance at the dense pose above this: keep
    #                                   the matching pose (the pairs' own RANSAC gate is ransac_m)
    backend: str = "auto"
    depth_mode: str = "surface"
    seed: int = 0
    later_viewpoints: Optional[int] = None  # renders per iteration after the first (None: n_viewpoints)
    retry_offset_m: float = 0.4       # too few consistent pairs at the first iteration: render up to 7 more views,
    retry_turn_deg: float = 12.0      # the start itself widened by retry_margin_deg, then six this far around it
    #                                   (and turned this much), one at a time, pooled until the pool agrees on a
    #                                   pose (0: no retry)
    retry_margin_deg: float = 15.0    # (0: no widened view). Tuning segment, starts 1 m / 45 deg off: 10 of 15
    #                                   localized with session 7's retries (0.25 m, no widened view), 11 with the
    #                                   widened view, 12 with it and 0.4 m (25 deg: 10), none wrong; starts
    #                                   0.5 m / 20 deg: the same 14 of 15, same poses
    dense_points: int = 30000         # map surface samples for the dense stage (icp_target "map")
    depth_bias: str = "map"           # "map": shift each render's depth by how far it lies in front of the disc
    #                                   centres (render_depth_bias); "none": the rendered depth as it is
    icp_target: str = "map"           # "map": the Gaussians' centres and disc normals; "render": the rendered depth
    bootstrap_pnp: bool = True        # with goal depth: the first iteration finds no rigid pose -> a 2D-3D absolute
    #                                   pose (pycolmap) on its matches, when min_inliers agree, is the next start
    rescue_residual_m: float = 0.05   # with the dense stage: a matching residual between max_residual_m and this
    #                                   is not rejected outright; the dense stage decides (rescue_* below)
    rescue_dense_residual_m: float = 0.006  # ... it must keep its pose with a median point-to-plane residual under
    rescue_min_overlap: float = 0.25  # ... this and this fraction of the map samples associated (tuning segment
    #                                   0..299, correct poses: 0.46-0.49 cm and 0.29-0.33)

    def validate(self) -> "FineConfig":
        from iglnav_geo.localize.matching import MATCHERS

        if self.matcher not in MATCHERS:
            raise ConfigError(f"unknown matcher '{self.matcher}'", "FineConfig.matcher", f"one of {list(MATCHERS)}")
        if self.robust not in ("huber", "cauchy"):
            raise ConfigError(f"unknown robust loss '{self.robust}'", "FineConfig.robust", "huber or cauchy")
        if self.icp_target not in ("map", "render"):
            raise ConfigError(f"unknown ICP target '{self.icp_target}'", "FineConfig.icp_target", "map or render")
        if self.depth_bias not in ("map", "none"):
            raise ConfigError(f"unknown depth bias mode '{self.depth_bias}'", "FineConfig.depth_bias", "map or none")
        if self.match_width < 16:
            raise ConfigError(f"match width {self.match_width}", "FineConfig.match_width", ">= 16 pixels")
        if self.n_viewpoints < 1 or self.max_iterations < 1 or self.min_inliers < 4:
            raise ConfigError("n_viewpoints / max_iterations / min_inliers too small", "FineConfig",
                              "n_viewpoints >= 1, max_iterations >= 1, min_inliers >= 4")
        for k in ("sigma_px", "sigma_depth_m", "ransac_m", "pnp_px", "converge_m", "converge_deg", "robust_k",
                  "default_hfov_deg"):
            if not getattr(self, k) > 0:
                raise ConfigError(f"{k} is {getattr(self, k)}", f"FineConfig.{k}", "> 0")
        return self

    def to_dict(self) -> dict:
        return asdict(self)


# ---------------------------------------------------------------------------------------------- shared helpers
def goal_camera(goal: GoalImage, default_hfov_deg: float = 60.0) -> tuple[Camera, bool]:
    """The goal photo's camera and whether it is known. Unknown: centred, square pixels, the hint's (or the
    default) horizontal field of view."""
    rgb = check_goal(goal)
    h, w = rgb.shape[:2]
    if goal.camera is not None:
        if (goal.camera.width, goal.camera.height) != (w, h):
            raise CameraError(f"goal camera is {goal.camera.width}x{goal.camera.height} but the photo is {w}x{h}",
                              f"goal '{goal.name}' camera", "the photo's size")
        return goal.camera, True
    hfov = goal.hfov_hint if goal.hfov_hint is not None else math.radians(default_hfov_deg)
    return Camera.from_hfov(w, h, float(hfov)), False


def check_goal(goal: GoalImage) -> np.ndarray:
    rgb = np.asarray(goal.rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.size == 0 or rgb.dtype != np.uint8:
        raise DataError(f"goal photo has shape {rgb.shape} and dtype {rgb.dtype}", f"goal '{goal.name}'",
                        "an (H, W, 3) uint8 RGB image")
    if goal.depth is not None and np.asarray(goal.depth).shape != rgb.shape[:2]:
        raise DataError(f"goal depth is {np.asarray(goal.depth).shape[::-1]} but the photo is {rgb.shape[1::-1]}",
                        f"goal '{goal.name}' depth", "a depth image of the photo's size")
    return rgb


def as_render_gaussians(gaussians):
    """Gaussians as detached float32 CPU torch tensors (what :func:`render_view` takes), without the per-Gaussian
    ``features`` (the renderer does not read them; culling would copy them for every localization)."""
    import torch

    g = gaussians if isinstance(gaussians.means, torch.Tensor) else gaussians.to_torch()
    return type(g)(**{k: (None if v is None or k == "features" else v.detach().float()) for k, v in vars(g).items()})


def render_view(g, camera: Camera, T_world_cam: np.ndarray, backend: str = "auto", depth_mode: str = "surface",
                min_alpha: float = 0.5):
    """Render at ``T_world_cam``: (rgb (H, W, 3) uint8, depth (H, W) float32 metres with 0 where the map covers
    less than ``min_alpha``, coverage mask (H, W) bool)."""
    import torch

    from iglnav_geo.render import rasterize

    with torch.no_grad():
        rgb, depth, alpha, _ = rasterize(g, camera, torch.as_tensor(np.asarray(T_world_cam), dtype=torch.float32),
                                         backend=backend, depth_mode=depth_mode)
    cover = alpha.numpy() >= min_alpha
    d = np.where(cover, depth.numpy(), 0.0).astype(np.float32)
    rgb8 = (rgb.clamp(0, 1).numpy() * 255.0 + 0.5).astype(np.uint8)
    return rgb8, d, cover & (d > 0)


def render_depth_bias(g, camera: Camera, T: np.ndarray, depth: np.ndarray, gate_m: float = 0.03,
                      max_points: int = 50000) -> float:
    """How far the rendered surface lies in front of the map's disc centres: the median of (a centre's depth -
    the rendered depth at its pixel) over the centres within ``gate_m`` of the render (0 when too few). Opaque
    overlapping discs render the nearest layer: on 7-Scenes maps 1.1-1.3 cm in front of the median centre."""
    from iglnav_geo.localize.icp import _np32

    means = _np32(g.means)
    if len(means) > max_points:
        means = means[:: int(math.ceil(len(means) / max_points))]
    c = (means - np.asarray(T[:3, 3], np.float32)) @ np.asarray(T[:3, :3], np.float32)
    uv, z = camera.project(c)
    ok = (z > 0) & camera.in_image(uv)
    iu = np.rint(uv[ok, 0]).astype(int).clip(0, camera.width - 1)
    iv = np.rint(uv[ok, 1]).astype(int).clip(0, camera.height - 1)
    d = depth[iv, iu]
    dz = z[ok] - d
    sel = (d > 0) & (np.abs(dz) < gate_m)
    return float(np.median(dz[sel])) if sel.sum() >= 100 else 0.0


def wide_camera(cam: Camera, margin_deg: float) -> Optional[Camera]:
    """``cam`` with its view widened by ``margin_deg`` on every side (same centre ray and focal): a render that
    still covers the goal's view when the start is turned away from it. None when ``margin_deg`` is 0."""
    if margin_deg <= 0:
        return None

    def side(f, c, n):
        lo = math.atan((c + 0.5) / f) + math.radians(margin_deg)
        hi = math.atan((n - 0.5 - c) / f) + math.radians(margin_deg)
        lo, hi = min(lo, math.radians(80)), min(hi, math.radians(80))
        return f * math.tan(lo), f * math.tan(hi)
    l, r = side(cam.fx, cam.cx, cam.width)
    t, b = side(cam.fy, cam.cy, cam.height)
    w, h = int(math.ceil(l + r)), int(math.ceil(t + b))
    return Camera(w, h, cam.fx, cam.fy, l - 0.5, t - 0.5)


def resize_goal(rgb: np.ndarray, depth: Optional[np.ndarray], camera: Camera, scale: float):
    import cv2

    if scale == 1.0:
        return rgb, depth, camera
    cam = camera.scaled(scale)
    rgb = cv2.resize(rgb, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
    if depth is not None:
        depth = cv2.resize(np.asarray(depth, np.float32), (cam.width, cam.height), interpolation=cv2.INTER_NEAREST)
    return rgb, depth, cam


def sample_depth(depth: np.ndarray, uv: np.ndarray, max_jump: float) -> np.ndarray:
    """Depth at the nearest pixel of each ``uv`` (N, 2); 0 where invalid, outside, or where the 3x3 neighbourhood
    spans more than ``max_jump`` metres (a depth edge: the match may sit on either surface)."""
    h, w = depth.shape
    iu = np.rint(uv[:, 0]).astype(int)
    iv = np.rint(uv[:, 1]).astype(int)
    ok = (iu >= 1) & (iu < w - 1) & (iv >= 1) & (iv < h - 1)
    out = np.zeros(len(uv), np.float64)
    if not ok.any():
        return out
    iu, iv = iu[ok], iv[ok]
    win = np.stack([depth[iv + dv, iu + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)], 1).astype(np.float64)
    valid = (win > 0).all(1) & (win.max(1) - win.min(1) <= max_jump)
    out[np.flatnonzero(ok)[valid]] = win[valid, 4]
    return out


def viewpoints_around(T: np.ndarray, n: int, offset: float, radius: float) -> list[np.ndarray]:
    """``T`` and ``n - 1`` viewpoints sideways / up-down of it, each turned to look at the point ``radius`` ahead."""
    out = [np.asarray(T, np.float64)]
    dirs = [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (0.7, 0.7), (-0.7, -0.7)]
    ang = math.atan2(offset, radius)
    for k in range(n - 1):
        dx, dy = dirs[k % len(dirs)]
        # camera moves by (dx, dy) * offset in its own x / y, and turns back towards the point on its axis:
        # a move along +x needs a rotation about -y, a move along +y one about +x
        xi = np.array([dx * offset, dy * offset, 0.0, dy * ang, -dx * ang, 0.0])
        out.append(out[0] @ se3.se3_exp(xi))
    return out


def retry_viewpoints(T: np.ndarray, offset: float, radius: float, turn_deg: float) -> list[np.ndarray]:
    """Views further around ``T`` for a start that may be far off: moved ``offset`` sideways (camera x, each turned
    back to the point ``radius`` ahead), forwards and backwards (camera z), and turned ``turn_deg`` left and right
    in place."""
    T = np.asarray(T, np.float64)
    ang = math.atan2(offset, radius)
    t = math.radians(turn_deg)
    xis = [(offset, 0, 0, 0, -ang, 0), (-offset, 0, 0, 0, ang, 0), (0, 0, offset, 0, 0, 0), (0, 0, -offset, 0, 0, 0),
           (0, 0, 0, 0, t, 0), (0, 0, 0, 0, -t, 0)]
    return [T @ se3.se3_exp(np.array(x, np.float64)) for x in xis]


# ---------------------------------------------------------------------------------------------- GTSAM factor
def point_pair_error(X: np.ndarray, V: np.ndarray, p: np.ndarray, q: np.ndarray, jacobians: bool = False):
    """Residual ``p - X^-1 V q`` (3,), in the GOAL camera frame, of a goal point ``p`` (goal camera frame, from the
    goal depth) and a rendered point ``q`` (the viewpoint's camera frame, from the rendered depth); poses
    ``X = T_world_goal``, ``V = T_world_view`` (4x4). In the goal camera frame the noise is anisotropic and fixed:
    tight across the goal pixel's ray (pixel precision), loose along it (depth noise). With ``jacobians``: also the
    (3, 6) derivatives w.r.t. right perturbations ``X Exp(xi)``, ``V Exp(xi)`` in GTSAM's tangent order
    (rotation, translation)."""
    RX, RV = X[:3, :3], V[:3, :3]
    w = RV @ q + V[:3, 3]
    c = RX.T @ (w - X[:3, 3])
    e = p - c
    if not jacobians:
        return e
    HX = np.hstack([-se3.hat(c), np.eye(3)])
    RXV = RX.T @ RV
    HV = np.hstack([RXV @ se3.hat(q), -RXV])
    return e, HX, HV


def pair_covariance(p: np.ndarray, sigma_px: float, focal: float, sigma_depth: float) -> np.ndarray:
    """(3, 3) covariance of a goal point ``p`` (camera frame): ``sigma_px`` pixels across its ray (at its depth and
    ``focal``), ``sigma_depth`` metres along it."""
    r = p / max(np.linalg.norm(p), 1e-9)
    lat = (sigma_px * p[2] / focal) ** 2
    return lat * (np.eye(3) - np.outer(r, r)) + sigma_depth ** 2 * np.outer(r, r)


def point_pair_factor(key_x: int, key_v: int, p: np.ndarray, q: np.ndarray, noise):
    """GTSAM factor between the goal pose ``key_x`` and a viewpoint pose ``key_v``: :func:`point_pair_error`."""
    import gtsam

    p = np.asarray(p, np.float64)
    q = np.asarray(q, np.float64)

    def error(this, values, H):
        X = values.atPose3(this.keys()[0]).matrix()
        V = values.atPose3(this.keys()[1]).matrix()
        if H is None:
            return point_pair_error(X, V, p, q)
        e, HX, HV = point_pair_error(X, V, p, q, True)
        H[0] = HX
        H[1] = HV
        return e

    return gtsam.CustomFactor(noise, [key_x, key_v], error)


def robust_weights(r: np.ndarray, robust: str, k: float) -> np.ndarray:
    """IRLS weights of whitened residual norms ``r`` under GTSAM's Huber / Cauchy M-estimators (threshold k)."""
    if robust == "huber":
        return np.where(r <= k, 1.0, k / np.maximum(r, 1e-12))
    return 1.0 / (1.0 + (r / k) ** 2)


def irls_pose(T0: np.ndarray, P: np.ndarray, W: np.ndarray, L: np.ndarray, robust: str = "huber", k: float = 1.345,
              iterations: int = 30, tol: float = 1e-9) -> np.ndarray:
    """The same robust point-pair problem as :func:`solve_pose_graph` with the viewpoints held fixed, solved in
    numpy by iteratively reweighted Gauss-Newton: goal points ``P`` (N, 3, goal camera frame), their rendered
    partners ``W`` (N, 3, world), whitening matrices ``L`` (N, 3, 3, ``L^T L = C^-1``). Residual ``p - X^-1 w``;
    update ``R <- R Exp(phi)``, ``t <- t + R v`` (GTSAM's Pose3 retract, tangent order (phi, v))."""
    T = np.asarray(T0, np.float64).copy()
    n = len(P)
    if n < 3:
        return T
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    for _ in range(int(iterations)):
        R, t = T[:3, :3], T[:3, 3]
        c = (W - t) @ R
        e = P - c
        we = np.einsum("nij,nj->ni", L, e)
        wgt = robust_weights(np.linalg.norm(we, axis=1), robust, k)
        J = np.einsum("nij,njk->nik", L, np.concatenate([-se3.hat(c), eye], axis=2))   # (N, 3, 6)
        H = np.einsum("n,nji,njk->ik", wgt, J, J)
        g = np.einsum("n,nji,nj->i", wgt, J, we)
        try:
            dx = -np.linalg.solve(H + 1e-12 * np.eye(6), g)
        except np.linalg.LinAlgError:
            break
        Rn = R @ se3.so3_exp(dx[:3])
        T = se3.make_pose(Rn, t + R @ dx[3:])
        if np.linalg.norm(dx) < tol:
            break
    return T


def solve_pose_graph(T0: np.ndarray, views: list[np.ndarray], pairs: list[tuple[int, np.ndarray, np.ndarray]],
                     covariances: list[np.ndarray], robust: str = "huber", k: float = 1.345,
                     view_sigma: float = 1e-4, presolve: bool = True, max_iterations: int = 30):
    """Goal pose from point pairs in one GTSAM graph: ``X`` (initial ``T0``) and the rendered viewpoints
    ``views[k]`` (tight priors: a render's pose is exact), one robust :func:`point_pair_factor` per
    ``(k, p_goal, q_view)`` in ``pairs`` with Gaussian noise ``covariances[i]`` (goal camera frame), solved by
    Levenberg-Marquardt. ``presolve``: ``X`` starts from :func:`irls_pose` (the same problem, viewpoints fixed,
    vectorised numpy), so GTSAM's Python factors are evaluated for a few iterations instead of ~30 (the solution is
    the same within the LM tolerance). Returns (T_world_goal (4, 4), whitened residual norms per pair)."""
    import gtsam

    if presolve and pairs:
        Pp = np.array([p for _, p, _ in pairs], np.float64)
        Ww = np.array([views[j][:3, :3] @ q + views[j][:3, 3] for j, _, q in pairs], np.float64)
        Lw = np.linalg.cholesky(np.linalg.inv(np.asarray(covariances, np.float64))).transpose(0, 2, 1)
        T0 = irls_pose(T0, Pp, Ww, Lw, robust, k)

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    X = gtsam.symbol("x", 0)
    values.insert(X, gtsam.Pose3(np.asarray(T0, np.float64)))
    prior = gtsam.noiseModel.Isotropic.Sigma(6, view_sigma)
    for j, V in enumerate(views):
        key = gtsam.symbol("v", j)
        values.insert(key, gtsam.Pose3(np.asarray(V, np.float64)))
        graph.add(gtsam.PriorFactorPose3(key, gtsam.Pose3(np.asarray(V, np.float64)), prior))
    est = gtsam.noiseModel.mEstimator
    whiten = []
    for (j, p, q), C in zip(pairs, covariances):
        m = est.Huber.Create(k) if robust == "huber" else est.Cauchy.Create(k)
        noise = gtsam.noiseModel.Robust.Create(m, gtsam.noiseModel.Gaussian.Covariance(np.asarray(C, np.float64)))
        graph.add(point_pair_factor(X, gtsam.symbol("v", j), p, q, noise))
        whiten.append(np.linalg.cholesky(np.linalg.inv(C)).T)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(max_iterations))
    params.setRelativeErrorTol(1e-7)
    res = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    T = res.atPose3(X).matrix()
    if not pairs:
        return T, np.zeros(0)
    Vs = [res.atPose3(gtsam.symbol("v", j)).matrix() for j in range(len(views))]
    Pp = np.array([p for _, p, _ in pairs], np.float64)
    Ww = np.array([Vs[j][:3, :3] @ q + Vs[j][:3, 3] for j, _, q in pairs], np.float64)
    e = Pp - (Ww - T[:3, 3]) @ T[:3, :3]                      # point_pair_error, vectorised
    r = np.linalg.norm(np.einsum("nij,nj->ni", np.asarray(whiten), e), axis=1)
    return T, r


def kabsch(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rigid ``T`` (4, 4) minimising ``sum |T p_i - q_i|^2`` (p, q (N, 3), N >= 3)."""
    mp, mq = p.mean(0), q.mean(0)
    U, _, Vt = np.linalg.svd((p - mp).T @ (q - mq))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return se3.make_pose(R, mq - R @ mp)


def kabsch_batch(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`kabsch` for a batch of point sets ``p``, ``q`` (B, K, 3): rotations (B, 3, 3), translations (B, 3)."""
    mp, mq = p.mean(1, keepdims=True), q.mean(1, keepdims=True)
    U, _, Vt = np.linalg.svd(np.einsum("bki,bkj->bij", p - mp, q - mq))
    d = np.sign(np.linalg.det(np.einsum("bji,bkj->bik", Vt, U)))       # det(V U^T)
    D = np.zeros((len(p), 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.einsum("bji,bjk,blk->bil", Vt, D, U)                         # V D U^T
    t = mq[:, 0] - np.einsum("bij,bj->bi", R, mp[:, 0])
    return R, t


def ransac_rigid(p: np.ndarray, q: np.ndarray, thresh: float, iterations: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Rigid RANSAC on 3D pairs: (T (4, 4), inlier mask (N,)); the best minimal model refitted on its inliers.
    Every minimal sample is drawn and scored at once (batched Kabsch; degenerate near-collinear triples are
    skipped)."""
    n = len(p)
    best = np.zeros(n, bool)
    if n < 3:
        return np.eye(4), best
    idx = np.stack([rng.choice(n, 3, replace=False) for _ in range(int(iterations))])
    P3, Q3 = p[idx], q[idx]
    # rank >= 2: the triple spans a triangle (its two edge vectors' cross product is not ~0)
    area = np.linalg.norm(np.cross(P3[:, 1] - P3[:, 0], P3[:, 2] - P3[:, 0]), axis=1)
    ok = area > 1e-3 * np.maximum(1e-9, np.linalg.norm(P3[:, 1] - P3[:, 0], axis=1))
    if not ok.any():
        return np.eye(4), best
    R, t = kabsch_batch(P3[ok], Q3[ok])
    counts = np.empty(len(R), int)
    masks = []
    for c0 in range(0, len(R), 64):     # chunks: (64, N, 3) residuals at a time
        res = np.einsum("bij,nj->bni", R[c0:c0 + 64], p) + t[c0:c0 + 64, None] - q[None]
        m = np.einsum("bni,bni->bn", res, res) < thresh * thresh
        counts[c0:c0 + 64] = m.sum(1)
        masks.append(m)
    k = int(np.argmax(counts))          # the first best, as a sequential loop keeping strict improvements
    best = np.concatenate(masks)[k]
    if best.sum() < 3:
        return np.eye(4), np.zeros(n, bool)
    for _ in range(2):  # refit on the inliers, re-select
        T = kabsch(p[best], q[best])
        inl = np.linalg.norm(p @ T[:3, :3].T + T[:3, 3] - q, axis=1) < thresh
        if inl.sum() < 3:
            break
        best = inl
    return kabsch(p[best], q[best]), best


def absolute_pose(uv: np.ndarray, X_world: np.ndarray, camera: Camera, max_error_px: float, refine_focal: bool,
                  seed: int = 0):
    """pycolmap LO-RANSAC + refinement of a camera pose from 2D-3D pairs. Returns (T_world_cam, camera, inlier
    mask) or None when it fails. ``refine_focal``: a SIMPLE_PINHOLE camera whose focal is estimated and refined."""
    import pycolmap

    if len(uv) < 6:
        return None
    if refine_focal:
        cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=camera.width, height=camera.height,
                              params=[0.5 * (camera.fx + camera.fy), camera.cx, camera.cy])
    else:
        cam = pycolmap.Camera(model="PINHOLE", width=camera.width, height=camera.height,
                              params=[camera.fx, camera.fy, camera.cx, camera.cy])
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.estimate_focal_length = bool(refine_focal)
    est.ransac.max_error = float(max_error_px)
    est.ransac.random_seed = int(seed)
    ref = pycolmap.AbsolutePoseRefinementOptions()
    ref.refine_focal_length = bool(refine_focal)
    out = pycolmap.estimate_and_refine_absolute_pose(np.asarray(uv, np.float64), np.asarray(X_world, np.float64),
                                                     cam, est, ref)
    if out is None:
        return None
    T = se3.inverse(np.vstack([np.asarray(out["cam_from_world"].matrix(), np.float64).reshape(3, 4), [0, 0, 0, 1]]))
    if refine_focal:
        f, cx, cy = (float(v) for v in cam.params)
        if not (f > 0 and math.isfinite(f)):
            return None
        camera = Camera(camera.width, camera.height, f, f, cx, cy)
    return T, camera, np.asarray(out["inlier_mask"], bool)


def reprojection_px(T: np.ndarray, camera: Camera, uv: np.ndarray, X_world: np.ndarray) -> np.ndarray:
    pc = (X_world - T[:3, 3]) @ T[:3, :3]
    pix, z = camera.project(pc)
    err = np.linalg.norm(pix - uv, axis=1)
    return np.where(z > 0, err, np.inf)


# ---------------------------------------------------------------------------------------------- the localizer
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

    # one render + match + lift per viewpoint
    def _observe(self, g, cam, views, rgb, depth, first_id=0, render_cam=None):
        cfg = self.config
        rcam = cam if render_cam is None else render_cam
        obs = []
        for k, V in enumerate(views):
            r_rgb, r_depth, r_mask = render_view(g, rcam, V, cfg.backend, cfg.depth_mode, cfg.min_alpha)
            bias = 0.0
            if cfg.depth_bias == "map":
                bias = render_depth_bias(g, rcam, V, r_depth)
                r_depth = np.where(r_depth > 0, r_depth + bias, 0.0).astype(np.float32)
            m = self.matcher.match(rgb, r_rgb, None if depth is None else depth > 0, r_mask)
            keep = m.inliers
            zr = sample_depth(r_depth, m.uv_b[keep], cfg.max_depth_jump_m)
            ok = zr > 0
            zg = None
            if depth is not None:
                zg = sample_depth(depth, m.uv_a[keep], cfg.max_depth_jump_m)
                ok &= zg > 0
            uv_a, uv_b = m.uv_a[keep][ok], m.uv_b[keep][ok]
            q_cam = rcam.backproject(uv_b, zr[ok])
            obs.append({"view": first_id + k, "T_view": V, "uv_goal": uv_a, "uv_render": uv_b, "q_cam": q_cam,
                        "X_world": q_cam @ V[:3, :3].T + V[:3, 3], "z_goal": None if zg is None else zg[ok],
                        "matches": len(m), "verified": m.n_inliers, "render": (r_rgb, r_mask) if k == 0 else None,
                        "render_depth": r_depth if k == 0 else None, "depth_bias_m": bias})
        return obs

    def localize(self, goal: GoalImage, T_init: np.ndarray) -> FineResult:
        cfg = self.config
        t_start = time.perf_counter()
        rgb = check_goal(goal)
        T = se3.validate_pose(np.asarray(T_init, np.float64), "T_init")
        cam_full, known = goal_camera(goal, cfg.default_hfov_deg)
        depth = None if goal.depth is None else np.asarray(goal.depth, np.float32)
        scale = min(1.0, cfg.match_width / rgb.shape[1])
        rgb_s, depth_s, cam = resize_goal(rgb, depth, cam_full, scale)
        rng = np.random.default_rng(cfg.seed)
        g = self.g
        if cfg.cull_margin is not None:
            from iglnav_geo.render.refine import _cull

            g = _cull(g, cam, T, float(cfg.cull_margin))
        iterations: list[dict] = []
        info: dict = {"config": cfg.to_dict(), "camera_known": known, "goal_depth": depth is not None}
        refine_focal = not known
        status, reason, last = "not_localized", "", None
        pool: list[dict] = []
        use_icp = cfg.icp and depth_s is not None
        first_it = 0
        retried = weak = False
        for it in range(cfg.max_iterations):
            t0 = time.perf_counter()
            # unknown focal: 2D-3D (pycolmap) until the focal settles, then 3D pairs if the goal has depth
            use_depth = depth_s is not None and not refine_focal
            nv = cfg.n_viewpoints if (it == 0 or cfg.later_viewpoints is None) else cfg.later_viewpoints
            views = viewpoints_around(T, nv, cfg.viewpoint_offset_m, cfg.orbit_radius_m)
            obs = self._observe(g, cam, views, rgb_s, depth_s, len(pool))
            pool.extend(obs)   # every render so far is an exact view of the map: all of them form one graph
            if it == 0:
                info["first_matches"] = {"uv_goal": np.concatenate([o["uv_goal"] for o in obs]),
                                         "X_world": np.concatenate([o["X_world"] for o in obs]),
                                         "camera": cam.to_dict()}
                if cfg.baseline:
                    info["baseline"] = self._baseline(info["first_matches"], cam, not known)
            rec = {"iteration": it, "mode": "3d-3d" if use_depth else "2d-3d",
                   "matches": sum(o["matches"] for o in obs),
                   "verified": sum(o["verified"] for o in obs), "lifted": sum(len(o["uv_goal"]) for o in obs)}
            step = self._step_3d(T, cam, pool, rng, it) if use_depth else self._step_2d(T, cam, pool, refine_focal)
            if step["T"] is None and it == first_it and cfg.retry_offset_m > 0:
                # the start may be far off: renders from further around it, pooled with the first ones, one at a
                # time until the pool agrees on a pose (each render costs as much as the rest of a localization)
                more = [(V, None) for V in retry_viewpoints(T, cfg.retry_offset_m, cfg.orbit_radius_m,
                                                             cfg.retry_turn_deg)]
                wide = wide_camera(cam, cfg.retry_margin_deg)
                if wide is not None:        # first the start itself, seeing further to every side
                    more.insert(0, (T, wide))
                n_more = 0
                for V, rc in more:
                    obs2 = self._observe(g, cam, [V], rgb_s, depth_s, len(pool), rc)
                    n_more += 1
                    pool.extend(obs2)
                    obs = obs + obs2
                    for o in obs2:
                        o["render"] = o["render_depth"] = None
                    rec["matches"] += sum(o["matches"] for o in obs2)
                    rec["verified"] += sum(o["verified"] for o in obs2)
                    rec["lifted"] += sum(len(o["uv_goal"]) for o in obs2)
                    step = (self._step_3d(T, cam, pool, rng, it) if use_depth
                            else self._step_2d(T, cam, pool, refine_focal))
                    if step["T"] is not None:
                        break
                rec["retry_views"] = n_more
                retried = True
            if step["T"] is None and it == 0 and use_depth and cfg.bootstrap_pnp and it + 1 < cfg.max_iterations:
                # the start is far off (an agent pose where the stopper fired, metres away and turned): the 3D
                # pairs' 5 cm RANSAC finds no pose, but a 2D-3D absolute pose on the same matches (a pixel gate,
                # tolerant of a wide baseline) can give a start close enough to re-render from
                uv = np.concatenate([o["uv_goal"] for o in pool])
                X = np.concatenate([o["X_world"] for o in pool])
                out = absolute_pose(uv, X, cam, cfg.pnp_px, False, cfg.seed) if len(uv) >= cfg.min_inliers else None
                n_in = 0 if out is None else int(out[2].sum())
                rec["bootstrap_pnp_inliers"] = n_in
                if n_in >= cfg.min_inliers:
                    dt, dr = se3.pose_error(out[0], T)
                    rec.update(step["record"])
                    rec.update({"bootstrap": "pnp", "step_m": dt, "step_deg": math.degrees(dr),
                                "seconds": time.perf_counter() - t0})
                    iterations.append(rec)
                    T = out[0]
                    pool = []   # the next renders are at the new start: its pairs alone form the graph
                    first_it = it + 1   # (and it may retry around that start too)
                    continue
            rec.update(step["record"])
            if step.get("inlier_masks") is not None:
                rec["fresh_inliers"] = int(sum(m.sum() for m in step["inlier_masks"][-len(obs):]))
            rec["seconds"] = time.perf_counter() - t0
            iterations.append(rec)
            last = (obs, step, len(pool) - len(obs))
            if step["T"] is None:
                reason = step["reason"]
                break
            dt, dr = se3.pose_error(step["T"], T)
            rec["step_m"], rec["step_deg"] = dt, math.degrees(dr)
            # a pose from the retry views or from few pairs: one more matching iteration at it before the dense
            # stage (fresh matches at a pose near the answer; a spurious consensus rarely survives them)
            weak = weak or retried or rec.get("ransac_inliers", math.inf) < cfg.handoff_min_inliers
            T = step["T"]
            if not use_depth and refine_focal:
                cam = step["camera"]
                rec["focal_px"] = cam.fx
                if dt < cfg.converge_m * 5 and math.degrees(dr) < cfg.converge_deg * 5:
                    refine_focal = False          # focal settled: keep it fixed from now on
                    if depth_s is not None:
                        continue                   # switch to 3D pairs: not converged yet in that mode
            if dt < cfg.converge_m and math.degrees(dr) < cfg.converge_deg and not refine_focal:
                status = "localized"
                break
            if (not use_depth and not refine_focal and it >= 2 and dt < cfg.converge_2d_m
                    and math.degrees(dr) < cfg.converge_2d_deg):
                status = "localized"   # 2D-3D: the pooled PnP wanders by a few mm between renders
                break
            if use_icp and use_depth and ((dt < cfg.icp_handoff_m and math.degrees(dr) < cfg.icp_handoff_deg
                                           and it >= 1) or (cfg.icp_after > 0 and it + 1 >= cfg.icp_after + weak)):
                status = "localized"   # close enough for the dense stage
                break
        else:
            d = iterations[-1]
            reason = (f"did not converge in {cfg.max_iterations} iterations (last step "
                      f"{100 * d.get('step_m', float('nan')):.1f} cm, {d.get('step_deg', float('nan')):.2f} deg)")
        rescue = ""
        if status == "localized":
            status, reason = self._accept(iterations[-1])
            if (status != "localized" and use_icp and iterations[-1]["mode"] == "3d-3d"
                    and self._fresh_agree(iterations[-1])
                    and iterations[-1]["median_residual_m"] <= cfg.rescue_residual_m):
                # a residual a little above the bound: the dense stage (goal depth against the map, independent
                # of the matches) decides; it must keep its pose and fit the map tightly
                status, rescue = "localized", reason
        if status == "localized" and use_icp and iterations[-1]["mode"] == "3d-3d":
            info["T_matching"] = np.asarray(T, np.float64).tolist()
            T = self._dense(g, cam, T, rgb_s, depth_s, last, info)
            d = info["icp"]
            if not d["kept"] and d.get("disagrees"):
                status, reason = "not_localized", f"the dense stage disagrees with the matching pose: {d['reason']}"
            elif rescue:
                lr = d["rounds"][-1] if d["rounds"] else {}
                fit = lr.get("median_residual_m", math.inf)
                frac = lr.get("inlier_fraction", 0.0)
                info["rescue"] = {"reason": rescue, "dense_median_residual_m": fit, "dense_inlier_fraction": frac}
                if not (d["kept"] and fit <= cfg.rescue_dense_residual_m and frac >= cfg.rescue_min_overlap):
                    status, reason = "not_localized", (f"{rescue}; the dense stage does not confirm the pose (kept "
                                                       f"{d['kept']}, map fit {100 * fit:.2f} cm, overlap {frac:.2f})")
                else:
                    info["rescue"]["accepted"] = True
        if status == "localized" and use_icp and cfg.verify:
            status, reason = self._verify(g, cam, T, rgb_s, depth_s, info)
        if status == "localized" and cfg.polish:
            T = self._polish(g, cam, T, rgb_s, depth_s, iterations, info)
        cam_out = cam if scale == 1.0 else cam.resized(cam_full.width, cam_full.height)
        conf = self._confidence(iterations[-1]) if status == "localized" else 0.0
        info["camera"] = cam_out.to_dict()
        if last is not None and last[0][0]["render"] is not None:
            o = last[0][0]
            masks = last[1].get("inlier_masks")
            info["last_render"] = {"rgb": o["render"][0], "uv_goal": o["uv_goal"], "uv_render": o["uv_render"],
                                   "inliers": None if masks is None else masks[last[2]], "scale": scale}
        return FineResult(status, T, conf, reason, iterations, time.perf_counter() - t_start, info)

    # ------------------------------------------------------------------ steps
    def _step_3d(self, T, cam, obs, rng, it):
        cfg = self.config
        p = [cam.backproject(o["uv_goal"], o["z_goal"]) for o in obs]
        P = np.concatenate(p)
        Q = np.concatenate([o["X_world"] for o in obs])
        n = len(P)
        rec = {"pairs": n}
        if n < cfg.min_inliers:
            return {"T": None, "record": rec, "reason": f"too few matches: {n} verified 3D pairs at iteration {it} "
                                                        f"(need {cfg.min_inliers})"}
        T_r, inl = ransac_rigid(P, Q, cfg.ransac_m, cfg.ransac_iterations, rng)
        rec["ransac_inliers"] = int(inl.sum())
        if inl.sum() < cfg.min_inliers:
            return {"T": None, "record": rec, "reason": f"too few consistent matches: {int(inl.sum())} of {n} 3D "
                                                        f"pairs agree on one pose (need {cfg.min_inliers})"}
        # start from the RANSAC pose only where the current estimate is worse on the inliers
        e_cur = np.median(np.linalg.norm(P[inl] @ T[:3, :3].T + T[:3, 3] - Q[inl], axis=1))
        e_r = np.median(np.linalg.norm(P[inl] @ T_r[:3, :3].T + T_r[:3, 3] - Q[inl], axis=1))
        T0 = T_r if e_r < e_cur else T
        views = {o["view"]: o["T_view"] for o in obs}
        ids = sorted(views)
        slot = {v: i for i, v in enumerate(ids)}
        pairs, covs, masks, off = [], [], [], 0
        focal = 0.5 * (cam.fx + cam.fy)
        use = inl.copy()
        if inl.sum() > cfg.max_factors:
            use[:] = False
            use[rng.choice(np.flatnonzero(inl), cfg.max_factors, replace=False)] = True
        for o, pp in zip(obs, p):
            m = inl[off:off + len(pp)]
            u = use[off:off + len(pp)]
            masks.append(m)
            off += len(pp)
            for a, b in zip(pp[u], o["q_cam"][u]):
                pairs.append((slot[o["view"]], a, b))
                covs.append(pair_covariance(a, cfg.sigma_px, focal, cfg.sigma_depth_m))
        T_new, r = solve_pose_graph(T0, [views[v] for v in ids], pairs, covs, cfg.robust, cfg.robust_k)
        Pi, Qi = P[inl], Q[inl]
        res_m = np.linalg.norm(Pi @ T_new[:3, :3].T + T_new[:3, 3] - Qi, axis=1)
        rec.update({"factors": len(pairs), "views": len(ids), "median_residual_m": float(np.median(res_m)),
                    "factor_inliers": int((r < 3.0).sum())})
        return {"T": T_new, "record": rec, "inlier_masks": masks}

    def _step_2d(self, T, cam, obs, refine_focal):
        cfg = self.config
        uv = np.concatenate([o["uv_goal"] for o in obs])
        X = np.concatenate([o["X_world"] for o in obs])
        rec = {"pairs": len(uv)}
        if len(uv) < cfg.min_inliers:
            return {"T": None, "record": rec, "reason": f"too few matches: {len(uv)} verified 2D-3D pairs "
                                                        f"(need {cfg.min_inliers})"}
        out = absolute_pose(uv, X, cam, cfg.pnp_px, refine_focal, cfg.seed)
        if out is None or out[2].sum() < cfg.min_inliers:
            k = 0 if out is None else int(out[2].sum())
            return {"T": None, "record": rec, "reason": f"absolute pose failed: {k} of {len(uv)} 2D-3D pairs agree "
                                                        f"(need {cfg.min_inliers})"}
        T_new, cam_new, inl = out
        err = reprojection_px(T_new, cam_new, uv[inl], X[inl])
        rec.update({"pnp_inliers": int(inl.sum()), "median_reprojection_px": float(np.median(err))})
        masks, off = [], 0
        for o in obs:
            masks.append(inl[off:off + len(o["uv_goal"])])
            off += len(o["uv_goal"])
        return {"T": T_new, "camera": cam_new, "record": rec, "inlier_masks": masks}

    def _accept(self, rec) -> tuple[str, str]:
        cfg = self.config
        if not self._fresh_agree(rec):
            # the pose came from earlier renders and the render at it does not confirm it (validation, no goal
            # depth: a start 46 cm off jumped 60 cm to a self-consistent wrong pose, 96 cm off; none of the 24 pairs
            # of the render there agreed with it, while correct poses keep 28-600 of theirs)
            return "not_localized", (f"the render at the final pose does not confirm it: {rec['fresh_inliers']} of "
                                     f"its pairs agree (need {cfg.min_inliers})")
        if rec["mode"] == "3d-3d":
            if rec["median_residual_m"] > cfg.max_residual_m:
                return "not_localized", (f"median point-pair residual {100 * rec['median_residual_m']:.1f} cm "
                                         f"above {100 * cfg.max_residual_m:.1f} cm")
        elif rec["median_reprojection_px"] > cfg.max_reprojection_px:
            return "not_localized", (f"median reprojection error {rec['median_reprojection_px']:.1f} px above "
                                     f"{cfg.max_reprojection_px:.1f} px")
        return "localized", ""

    def _fresh_agree(self, rec) -> bool:
        """The last iteration's own render supports the pose: at least ``min_inliers`` of its pairs are inliers."""
        return rec.get("fresh_inliers", math.inf) >= self.config.min_inliers

    def _confidence(self, rec) -> float:
        """In (0, 1): grows with the inlier count (half at 2 x min_inliers), falls with the residual."""
        cfg = self.config
        n = rec.get("ransac_inliers", rec.get("pnp_inliers", 0))
        c = n / (n + 2.0 * cfg.min_inliers)
        if rec["mode"] == "3d-3d":
            c *= math.exp(-(rec["median_residual_m"] / cfg.max_residual_m) ** 2)
        else:
            c *= math.exp(-(rec["median_reprojection_px"] / cfg.max_reprojection_px) ** 2)
        return float(c)

    def _baseline(self, first, cam, refine_focal):
        """pycolmap absolute pose on the first iteration's 2D-3D matches, no re-rendering."""
        t0 = time.perf_counter()
        out = absolute_pose(first["uv_goal"], first["X_world"], cam, self.config.pnp_px, refine_focal,
                            self.config.seed)
        ok = out is not None and out[2].sum() >= self.config.min_inliers
        return {"status": "localized" if ok else "not_localized",
                "T_world_cam": None if out is None else out[0].tolist(),
                "inliers": 0 if out is None else int(out[2].sum()), "pairs": int(len(first["uv_goal"])),
                "seconds": time.perf_counter() - t0}

    def _verify(self, g, cam, T, rgb, depth, info) -> tuple[str, str]:
        """One more render at the final pose: its fresh matches, lifted to 3D pairs, must agree with the pose
        (at least ``min_inliers`` and ``verify_fraction`` of them within ``ransac_m``). It stands in for the
        matching loop's own convergence check, which the early hand-over to the dense stage skips."""
        cfg = self.config
        t0 = time.perf_counter()
        obs = self._observe(g, cam, [T], rgb, depth)
        o = obs[0]
        P = cam.backproject(o["uv_goal"], o["z_goal"])
        r = np.linalg.norm(P @ T[:3, :3].T + T[:3, 3] - o["X_world"], axis=1)
        n_in = int((r < cfg.ransac_m).sum())
        frac = n_in / max(1, len(r))
        info["verify"] = {"pairs": int(len(r)), "within": n_in, "fraction": frac,
                          "median_m": float(np.median(r)) if len(r) else None, "seconds": time.perf_counter() - t0}
        if n_in < cfg.min_inliers or frac < cfg.verify_fraction:
            return "not_localized", (f"verification render: {n_in} of {len(r)} fresh 3D pairs within "
                                     f"{100 * cfg.ransac_m:.0f} cm of the final pose (need {cfg.min_inliers} and "
                                     f"{100 * cfg.verify_fraction:.0f}%)")
        return "localized", ""

    def _dense(self, g, cam, T, rgb, depth, last, info):
        """Point-to-plane ICP (+ the matched pairs) from the matching pose ``T``: against the map's disc centres
        (``icp_target="map"``, no rendering) or against the last render (+ colour), re-rendered at the ICP pose
        while it moves. Kept only when enough of the map agrees with the goal depth (``icp_min_overlap``), the
        pose stays within ``icp_max_move_*`` of the matching pose and the matched pairs still agree with it
        (median residual under ``max_residual_m``)."""
        from iglnav_geo.localize.icp import goal_cloud, icp, surface_from_depth

        cfg = self.config
        t0 = time.perf_counter()
        obs, step, _ = last
        o = obs[0]
        P, grey = goal_cloud(depth, cam, cfg.icp_stride, rgb if cfg.icp_colour_weight > 0 else None)
        pool_obs = [x for x in obs]
        masks = step.get("inlier_masks")
        pair_P = pair_Q = None
        if masks is not None and cfg.icp_pair_weight > 0:
            # the last step's pooled inlier pairs (its masks cover every observation in the pool, the last ones
            # are this iteration's)
            pp = [cam.backproject(x["uv_goal"], x["z_goal"])[m] for x, m in zip(pool_obs, masks[-len(pool_obs):])]
            qq = [x["X_world"][m] for x, m in zip(pool_obs, masks[-len(pool_obs):])]
            if pp:
                pair_P, pair_Q = np.concatenate(pp), np.concatenate(qq)
        T_icp, rounds = np.asarray(T, np.float64), []
        if cfg.icp_target == "map":
            from iglnav_geo.localize.icp import icp_to_map, map_points

            M = N = None
            T_sampled = T_icp
            for k in range(max(1, cfg.icp_rounds)):
                if M is None or se3.pose_error(T_icp, T_sampled)[0] > 0.03:
                    # samples a little beyond the view: one set serves the next rounds unless the pose moved far
                    M, N = map_points(g, T_icp, cam, cfg.dense_points, margin_px=-0.05 * cam.width, seed=cfg.seed)
                    T_sampled = T_icp
                T_prev = T_icp
                T_icp, inf = icp_to_map(depth, cam, M, N, T_icp, iterations=cfg.icp_iterations,
                                        sigma_m=cfg.icp_sigma_m, max_dist_m=tuple(cfg.icp_max_dist_m), pair_P=pair_P,
                                        pair_Q=pair_Q, pair_weight=cfg.icp_pair_weight,
                                        pair_sigma_m=cfg.icp_pair_sigma_m)
                inf["moved_m"], mr = se3.pose_error(T_icp, T_prev)
                inf["moved_deg"] = math.degrees(mr)
                rounds.append(inf)
                if inf.get("failed") or inf["moved_m"] < cfg.icp_rerender_m:
                    break
            return self._dense_accept(T, T_icp, rounds, P, pair_P, pair_Q, t0, info)
        surf = surface_from_depth(o["render_depth"], cam, o["T_view"], cfg.max_depth_jump_m,
                                  o["render"][0] if cfg.icp_colour_weight > 0 else None)
        for k in range(max(1, cfg.icp_rounds)):
            if k > 0:
                r_rgb, r_depth, _ = render_view(g, cam, T_icp, cfg.backend, cfg.depth_mode, cfg.min_alpha)
                surf = surface_from_depth(r_depth, cam, T_icp, cfg.max_depth_jump_m,
                                          r_rgb if cfg.icp_colour_weight > 0 else None)
            T_prev = T_icp
            T_icp, inf = icp(P, surf, T_icp, iterations=cfg.icp_iterations, sigma_m=cfg.icp_sigma_m,
                             max_dist_m=tuple(cfg.icp_max_dist_m), pair_P=pair_P, pair_Q=pair_Q,
                             pair_weight=cfg.icp_pair_weight, pair_sigma_m=cfg.icp_pair_sigma_m, grey=grey,
                             colour_weight=cfg.icp_colour_weight, colour_sigma=cfg.icp_colour_sigma)
            inf["moved_m"], mr = se3.pose_error(T_icp, T_prev)
            inf["moved_deg"] = math.degrees(mr)
            rounds.append(inf)
            if inf.get("failed") or inf["moved_m"] < cfg.icp_rerender_m:
                break
        return self._dense_accept(T, T_icp, rounds, P, pair_P, pair_Q, t0, info)

    def _dense_accept(self, T, T_icp, rounds, P, pair_P, pair_Q, t0, info):
        cfg = self.config
        dt, dr = se3.pose_error(T_icp, T)
        last_inf = rounds[-1]
        pair_res = (float(np.median(np.linalg.norm(pair_P @ T_icp[:3, :3].T + T_icp[:3, 3] - pair_Q, axis=1)))
                    if pair_P is not None and len(pair_P) else float("nan"))
        reason = ""
        if last_inf.get("failed"):
            reason = last_inf["failed"]
        elif last_inf.get("inlier_fraction", 0.0) < cfg.icp_min_overlap:
            reason = f"overlap {last_inf.get('inlier_fraction', 0.0):.2f} below {cfg.icp_min_overlap}"
        elif dt > cfg.icp_max_move_m or math.degrees(dr) > cfg.icp_max_move_deg:
            reason = f"moved {100 * dt:.1f} cm / {math.degrees(dr):.2f} deg from the matching pose"
        elif pair_P is not None and len(pair_P) and pair_res > cfg.icp_max_pair_residual_m:
            reason = (f"the matched pairs disagree with the dense pose: median residual {100 * pair_res:.1f} cm "
                      f"above {100 * cfg.icp_max_pair_residual_m:.1f} cm")
        kept = not reason
        # moved far or the pairs disagree: the matching pose itself is in doubt (an answer, not a fallback);
        # too little overlap or too few correspondences only leave the dense stage without a say
        # ... except a dense pose that ran far from the matching pose: whatever its overlap, the matching pose
        # is then in doubt (validation, --stage full: a self-consistent 80 cm wrong matching pose, ICP moved 69 cm
        # with overlap 0.17; correct poses move 1-9 cm)
        moved_far = dt > cfg.icp_max_move_m or math.degrees(dr) > cfg.icp_max_move_deg
        disagrees = bool(reason) and not last_inf.get("failed") and (
            last_inf.get("inlier_fraction", 0.0) >= cfg.icp_min_overlap or moved_far)
        info["icp"] = {"kept": kept, "reason": reason, "disagrees": disagrees, "rounds": rounds, "moved_m": dt, "moved_deg": math.degrees(dr),
                       "pair_median_residual_m": pair_res,
                       "points": int(len(P)), "pairs": 0 if pair_P is None else int(len(pair_P)),
                       "seconds": time.perf_counter() - t0}
        return T_icp if kept else T

    def _polish(self, g, cam, T, rgb, depth, iterations, info):
        """Photometric + depth descent from ``T``; kept only when it lowers the truncated mean point-pair residual
        (reprojection error without goal depth) of fresh matches rendered at the polished pose."""
        from iglnav_geo.render import pose_refine_photometric

        T_p, _ = pose_refine_photometric(g, cam, T, rgb, depth)
        views = viewpoints_around(T_p, self.config.n_viewpoints, self.config.viewpoint_offset_m,
                                  self.config.orbit_radius_m)
        obs = self._observe(g, cam, views, rgb, depth)
        if depth is not None:
            P = np.concatenate([cam.backproject(o["uv_goal"], o["z_goal"]) for o in obs])
            Q = np.concatenate([o["X_world"] for o in obs])

            def err(Tc):
                r = np.linalg.norm(P @ Tc[:3, :3].T + Tc[:3, 3] - Q, axis=1)
                return float(np.mean(np.minimum(r, self.config.ransac_m)))   # truncated: outliers count the cap
        else:
            uv = np.concatenate([o["uv_goal"] for o in obs])
            X = np.concatenate([o["X_world"] for o in obs])

            def err(Tc):
                return float(np.mean(np.minimum(reprojection_px(Tc, cam, uv, X), self.config.pnp_px)))
        if not len(obs) or sum(len(o["uv_goal"]) for o in obs) < self.config.min_inliers:
            info["polish"] = {"kept": False, "reason": "too few matches at the polished pose"}
            return T
        before, after = err(T), err(T_p)
        kept = after < before
        info["polish"] = {"kept": bool(kept), "error_before": before, "error_after": after,
                          "moved_m": se3.pose_error(T_p, T)[0]}
        return T_p if kept else T

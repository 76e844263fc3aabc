"""The rendering-based stopper: is the goal in view from the agent's current pose?

Render colour from the map at the agent's pose with the GOAL camera's intrinsics (what the goal camera would see
standing where the agent stands), match it with the goal photo, and count the matches a fundamental matrix
verifies (MAGSAC++), then check that those inliers are one goal camera seen from here (:func:`pose_check`: each
render pixel lifted with the rendered depth, the goal camera's pose by 2D-3D RANSAC). The goal is "in view" when
the F-matrix inliers exceed ``tau``, at least ``min_pose_inliers`` of them agree on that pose and it puts the goal
camera within ``max_distance_m``. All three are calibrated on simulator episodes (see the README for precision and
recall).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.errors import ConfigError
from iglnav_geo.localize.types import GoalImage


@dataclass
class StopperConfig(ConfigBase):
    tau: int = 22                  # fire when the verified inliers (count) exceed this
    matcher: str = "orb"           # "orb" | "sift": the feature matcher
    matcher_options: dict = field(default_factory=dict)  # the matcher's keyword arguments (its own defaults else)
    match_width: int = 320         # render and match at most this wide (pixels; the goal photo is scaled down)
    min_alpha: float = 0.5         # rendered pixels covered less than this (opacity, 0..1) are not matched
    min_coverage: float = 0.05     # the render covers less of the image than this (fraction): nothing to match,
    #                                silent
    default_hfov_deg: float = 60.0  # goal camera unknown and no hint: this horizontal field of view (degrees)
    min_pose_inliers: int = 12     # and at least this many of them (count) agree on one goal-camera pose
    #                                (pose_check; 0: no pose check)
    max_distance_m: float = 3.0    # and that pose puts the goal camera at most this far away (metres)
    pose_px: float = 4.0           # the pose check's reprojection bound (pixels at match_width)
    backend: str = "auto"          # renderer backend (see iglnav_geo.render.rasterize)
    seed: int = 0                  # seeds the matcher and the pose check's RANSAC

    def validate(self) -> "StopperConfig":
        if self.tau < 0:
            raise ConfigError(f"tau {self.tau}", "StopperConfig.tau", ">= 0 inliers")
        if self.min_pose_inliers < 0:
            raise ConfigError(f"min_pose_inliers {self.min_pose_inliers}", "StopperConfig.min_pose_inliers",
                              ">= 0 inliers")
        if not self.max_distance_m > 0:
            raise ConfigError(f"max_distance_m {self.max_distance_m}", "StopperConfig.max_distance_m", "> 0 m")
        if not self.pose_px > 0:
            raise ConfigError(f"pose_px {self.pose_px}", "StopperConfig.pose_px", "> 0 pixels")
        if self.match_width < 16:
            raise ConfigError(f"match width {self.match_width}", "StopperConfig.match_width", ">= 16 pixels")
        return self


@dataclass
class StopDecision:
    fire: bool
    inliers: int
    matches: int
    info: dict = field(default_factory=dict)


class Stopper:
    """``Stopper(gaussians, config).check(goal, T_world_cam) -> StopDecision``."""

    def __init__(self, gaussians, config: Optional[StopperConfig] = None):
        from iglnav_geo.localize.views import as_render_gaussians
        from iglnav_geo.localize.matching import make_matcher

        self.config = (config or StopperConfig()).validate()
        self.g = as_render_gaussians(gaussians)
        self.matcher = make_matcher(self.config.matcher, seed=self.config.seed, **self.config.matcher_options)

    def check(self, goal: GoalImage, T_world_cam: np.ndarray) -> StopDecision:
        from iglnav_geo.geometry import se3
        from iglnav_geo.localize.views import check_goal, goal_camera, render_view, resize_goal

        cfg = self.config
        t0 = time.perf_counter()
        rgb = check_goal(goal)
        T = se3.validate_pose(np.asarray(T_world_cam, np.float64), "T_world_cam")
        cam_full, known = goal_camera(goal, cfg.default_hfov_deg)
        rgb_s, _, cam = resize_goal(rgb, None, cam_full, min(1.0, cfg.match_width / rgb.shape[1]))
        info = {"camera_known": known, "tau": cfg.tau, "min_pose_inliers": cfg.min_pose_inliers,
                "max_distance_m": cfg.max_distance_m}
        if len(self.g.means) == 0:
            return StopDecision(False, 0, 0, {**info, "reason": "empty map", "seconds": time.perf_counter() - t0})
        r_rgb, r_depth, r_mask = render_view(self.g, cam, T, cfg.backend, "surface", cfg.min_alpha)
        cover = float(r_mask.mean())
        info["coverage"] = cover
        if cover < cfg.min_coverage:
            return StopDecision(False, 0, 0, {**info, "reason": "the map covers too little of the view",
                                              "seconds": time.perf_counter() - t0})
        m = self.matcher.match(rgb_s, r_rgb, None, r_mask)
        pose = pose_check(m, r_depth, cam, not known, cfg.pose_px, cfg.seed)
        info.update({"match": m.info, "pose": pose, "seconds": time.perf_counter() - t0})
        fire = (m.n_inliers > cfg.tau and pose["inliers"] >= cfg.min_pose_inliers
                and (cfg.min_pose_inliers == 0 or pose["distance_m"] <= cfg.max_distance_m))
        return StopDecision(fire, m.n_inliers, len(m), info)

    def to_dict(self) -> dict:
        return self.config.to_dict()


def pose_check(m, r_depth: np.ndarray, cam, refine_focal: bool, max_error_px: float, seed: int = 0) -> dict:
    """Whether the fundamental-matrix inliers of ``m`` (goal pixels ``uv_a``, render pixels ``uv_b``) are one
    goal camera seen from the rendered view: each render pixel lifted with the rendered depth, the goal camera's
    pose from these 2D-3D pairs (pycolmap LO-RANSAC, ``max_error_px``). Returns the pose's inliers and the goal
    camera's distance (m) and turn (deg) from the rendered view. (Also recorded on the tuning apartments: the
    inliers' spread over the image and the share one homography explains; not needed, the pose's inliers and
    distance alone separated the true firings from the false ones there.)"""
    from iglnav_geo.geometry import se3
    from iglnav_geo.localize.pnp import absolute_pose
    from iglnav_geo.localize.views import sample_depth

    out = {"inliers": 0, "distance_m": None, "turn_deg": None}
    uv_a, uv_b = m.uv_a[m.inliers], m.uv_b[m.inliers]
    z = sample_depth(r_depth, uv_b, 0.1)
    ok = z > 0
    if ok.sum() < 6:
        return out
    res = absolute_pose(uv_a[ok], cam.backproject(uv_b[ok], z[ok]), cam, max_error_px, refine_focal, seed)
    if res is None:
        return out
    T, _, inl = res
    return {"inliers": int(inl.sum()), "distance_m": float(np.linalg.norm(T[:3, 3])),
            "turn_deg": float(np.degrees(se3.rotation_angle(T[:3, :3])))}


def goal_in_view(T_goal: np.ndarray, T_agent: np.ndarray, goal_depth: np.ndarray, goal_cam, agent_cam,
                 max_distance_m: float = 2.0, min_overlap: float = 0.3, step: int = 8) -> tuple[bool, float, float]:
    """Ground truth for the stopper: (in view, distance m, overlap) where "in view" means the goal position is
    within ``max_distance_m`` of the agent's and at least ``min_overlap`` of the goal view's valid depth pixels
    (every ``step``-th) project into the agent's image in front of it (the agent camera, at the agent pose)."""
    d = float(np.linalg.norm(np.asarray(T_goal)[:3, 3] - np.asarray(T_agent)[:3, 3]))
    D = np.asarray(goal_depth)[::step, ::step]
    v, u = np.mgrid[0:goal_depth.shape[0]:step, 0:goal_depth.shape[1]:step]
    ok = D > 0
    if not ok.any():
        return False, d, 0.0
    uv = np.stack([u[ok], v[ok]], 1).astype(np.float64)
    P = goal_cam.backproject(uv, D[ok])
    Pw = P @ np.asarray(T_goal)[:3, :3].T + np.asarray(T_goal)[:3, 3]
    Ta = np.asarray(T_agent)
    Pa = (Pw - Ta[:3, 3]) @ Ta[:3, :3]
    pix, z = agent_cam.project(Pa)
    inside = (z > 0.05) & agent_cam.in_image(pix)
    ov = float(inside.mean())
    return (d <= max_distance_m and ov >= min_overlap), d, ov


def dense_agreement(gaussians, goal: GoalImage, T_world_cam: np.ndarray, width: int = 80, min_alpha: float = 0.5,
                    default_hfov_deg: float = 60.0) -> dict:
    """How well the whole goal photo agrees with the map rendered at a goal camera estimate ``T_world_cam``: both
    at ``width`` pixels, the normalized cross-correlation of their grey levels over the pixels the map covers.
    Feature matches (the stopper, PnP) see only what is distinctive; a photo texture repeated elsewhere gives a
    confident PnP at the copy, with the rotation right (walls share their directions) and the position metres
    off, while the rest of the render there (other walls, floor, furniture) disagrees with the photo. Returns
    ``{"coverage": share of pixels covered, "ncc": in [-1, 1] or None when fewer than 20 covered}``."""
    import cv2

    from iglnav_geo.localize.views import as_render_gaussians, check_goal, goal_camera, render_view, resize_goal

    rgb = check_goal(goal)
    cam_full, _ = goal_camera(goal, default_hfov_deg)
    rgb_s, _, cam = resize_goal(rgb, None, cam_full, min(1.0, width / rgb.shape[1]))
    g = as_render_gaussians(gaussians)
    if len(g.means) == 0:
        return {"coverage": 0.0, "ncc": None}
    r, _, mask = render_view(g, cam, np.asarray(T_world_cam, np.float64), "auto", "surface", min_alpha)
    cover = float(mask.mean())
    if mask.sum() < 20:
        return {"coverage": cover, "ncc": None}
    a = cv2.cvtColor(np.ascontiguousarray(rgb_s), cv2.COLOR_RGB2GRAY).astype(np.float64)[mask]
    b = cv2.cvtColor(np.ascontiguousarray(r), cv2.COLOR_RGB2GRAY).astype(np.float64)[mask]
    a, b = a - a.mean(), b - b.mean()
    den = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
    return {"coverage": cover, "ncc": float((a * b).sum() / den) if den > 0 else 0.0}

"""The fine stage's settings, one dataclass per step (see :mod:`iglnav_geo.localize.fine` for the steps).

``FineConfig`` holds the run-wide fields and one nested config per step: ``matching`` (render + match + lift),
``solve`` (the pose from the lifted pairs), ``converge`` (when the matching loop stops or hands over), ``retry``
(extra views when the first render is not enough), ``icp`` (the dense stage), ``accept`` (the gates of the answer).
Saved configs use the nested form (``{"icp": {"iterations": 12}}``); a flat key of the earlier one-level form
(``icp_iterations``) is refused by name with its new place (:data:`MOVED_KEYS`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Optional

from iglnav_geo.config import ConfigBase, config_from_dict
from iglnav_geo.errors import ConfigError

# the fine stage's matcher settings, under FineConfig.matcher_options (the stopper keeps the matchers' own
# defaults): ratio test threshold, ORB keypoints per image, FAST corner threshold (see /docs/tuning.md)
FINE_MATCHER_DEFAULTS = {"orb": {"ratio": 0.9, "n_features": 6000, "fast_threshold": 5}}


@dataclass
class MatchingConfig(ConfigBase):
    """Render the map around the estimate, match the goal photo with each render, lift the matches."""

    match_width: int = 320            # render and match at most this wide (pixels; the goal photo is scaled down)
    n_viewpoints: int = 1             # renders per iteration: the estimate and n-1 viewpoints around it
    viewpoint_offset_m: float = 0.15  # sideways offset of the extra viewpoints (metres), each turned to look at ...
    orbit_radius_m: float = 2.0       # ... the point this far ahead of the camera (metres)
    max_depth_jump_m: float = 0.05    # a lifted pixel's 3x3 neighbourhood must agree in depth within this (metres)
    min_alpha: float = 0.5            # rendered pixels covered less than this (opacity, 0..1) are not matched
    cull_margin: Optional[float] = 0.6  # render only Gaussians inside the start's view widened by this (radians
    #                                   each side); None: every Gaussian
    depth_bias: str = "map"           # "map": shift each render's depth by how far it lies in front of the disc
    #                                   centres (render_depth_bias, metres); "none": the rendered depth as it is

    def validate(self) -> "MatchingConfig":
        if self.depth_bias not in ("map", "none"):
            raise ConfigError(f"unknown depth bias mode '{self.depth_bias}'", "FineConfig.matching.depth_bias",
                              "map or none")
        if self.match_width < 16:
            raise ConfigError(f"match width {self.match_width}", "FineConfig.matching.match_width", ">= 16 pixels")
        if self.n_viewpoints < 1:
            raise ConfigError(f"n_viewpoints {self.n_viewpoints}", "FineConfig.matching.n_viewpoints", ">= 1")
        return self


@dataclass
class SolveConfig(ConfigBase):
    """The pose from the lifted pairs: rigid RANSAC + robust point-pair graph (goal depth), or PnP (without)."""

    robust: str = "huber"             # "huber" | "cauchy": the point-pair factors' M-estimator
    robust_k: float = 1.345           # its threshold, in sigmas (of the whitened residual)
    sigma_px: float = 1.5             # point-pair noise across the goal pixel's ray (pixels) ...
    sigma_depth_m: float = 0.02       # ... and along it (metres: goal depth noise + rendered depth error)
    ransac_m: float = 0.05            # rigid RANSAC inlier distance on the 3D pairs (metres)
    ransac_iterations: int = 300      # rigid RANSAC minimal samples (count)
    max_factors: int = 400            # at most this many point pairs in the graph (a seeded random subset of the
    #                                   RANSAC inliers; count)
    pnp_px: float = 4.0               # PnP inlier threshold (reprojection error, pixels at the matched scale)
    bootstrap_pnp: bool = True        # with goal depth: when the first iteration finds no rigid pose, a 2D-3D PnP
    #                                   on its matches (when accept.min_inliers agree) is the next start
    bootstrap_geometry: bool = True   # with goal depth, when that finds no start either: the goal depth registered
    #                                   to the map's surface around the start (FPFH + RANSAC + ICP,
    #                                   iglnav_geo.localize.global_reg) is the next start

    def validate(self) -> "SolveConfig":
        if self.robust not in ("huber", "cauchy"):
            raise ConfigError(f"unknown robust loss '{self.robust}'", "FineConfig.solve.robust", "huber or cauchy")
        for k in ("sigma_px", "sigma_depth_m", "ransac_m", "pnp_px", "robust_k"):
            if not getattr(self, k) > 0:
                raise ConfigError(f"{k} is {getattr(self, k)}", f"FineConfig.solve.{k}", "> 0")
        return self


@dataclass
class ConvergeConfig(ConfigBase):
    """When the matching loop stops (converged) or hands over to the dense stage."""

    converge_m: float = 0.003         # the loop stops when the pose step is under this (metres) ...
    converge_deg: float = 0.15        # ... and this (degrees)
    converge_2d_m: float = 0.01       # without goal depth it also stops from the third iteration on when the step
    converge_2d_deg: float = 0.5      # is under these (metres, degrees)
    handoff_m: float = 0.02           # with the dense stage: hand over from the second iteration on once the step
    handoff_deg: float = 1.0          # is under these (metres, degrees) ...
    handoff_after: int = 1            # ... or after this many matching iterations whatever the step (count; 0: only
    #                                   the step rule), one more when the pose is weak (below)
    handoff_min_inliers: int = 30     # a pose from fewer RANSAC inliers than this (count), or from the retry
    #                                   views, is weak: one more matching iteration before the hand-over

    def validate(self) -> "ConvergeConfig":
        for k in ("converge_m", "converge_deg"):
            if not getattr(self, k) > 0:
                raise ConfigError(f"{k} is {getattr(self, k)}", f"FineConfig.converge.{k}", "> 0")
        if self.handoff_after < 0:
            raise ConfigError(f"handoff_after {self.handoff_after}", "FineConfig.converge.handoff_after", ">= 0")
        return self


@dataclass
class RetryConfig(ConfigBase):
    """Too few consistent pairs at the first iteration: up to 9 more views, one at a time, pooled until the pool
    agrees on a pose: the start itself widened by ``margin_deg``, then eight around it."""

    offset_m: float = 0.4             # the moved views: this far sideways / forwards / backwards / up / down
    #                                   (metres; 0: no retry) ...
    turn_deg: float = 12.0            # ... and turned this much left / right in place (degrees)
    margin_deg: float = 15.0          # the widened view: the goal camera's view widened by this each side (degrees;
    #                                   0: no widened view)


@dataclass
class IcpConfig(ConfigBase):
    """The dense stage (goal depth only): point-to-plane ICP of the goal's depth against the map's disc centres
    and normals, with the matched 3D pairs as point-to-point terms (see :mod:`iglnav_geo.localize.icp`)."""

    enabled: bool = True              # run the dense stage when the goal has depth
    iterations: int = 12              # Gauss-Newton iterations per round (count)
    stride: int = 2                   # every stride-th goal pixel (at the matched scale) is an ICP point (pixels)
    sigma_m: float = 0.01             # Huber threshold of the point-to-plane residual (metres)
    max_dist_m: tuple = (0.10, 0.015)  # association gate, shrinking from the first to the last iteration (metres)
    pair_weight: float = 1.0          # weight of the matched 3D pairs (point-to-point; 0: no pair terms)
    pair_sigma_m: float = 0.02        # their noise (metres)
    rounds: int = 2                   # ICP rounds: another while the last one moved more than ...
    rerender_m: float = 0.005         # ... this (metres)
    dense_points: int = 30000         # map surface samples (disc centres in the view; count)
    min_overlap: float = 0.2          # fewer goal points associated within the gate (fraction): keep the matching
    #                                   pose
    max_move_m: float = 0.15          # the ICP pose further than this from the matching pose (metres) ...
    max_move_deg: float = 6.0         # ... or turned more than this (degrees): keep the matching pose, which is then
    #                                   in doubt (not localized)
    max_pair_residual_m: float = 0.05  # the matched pairs' median distance at the ICP pose above this (metres): keep
    #                                   the matching pose, which is then in doubt


@dataclass
class AcceptConfig(ConfigBase):
    """The gates of the answer: enough pairs, small residuals, the optional verification render."""

    min_inliers: int = 15             # fewer verified pairs (count): not localized
    max_residual_m: float = 0.03      # median point-pair residual above this at the end (metres): not localized
    max_reprojection_px: float = 3.0  # (without goal depth) median reprojection error above this (pixels): not
    #                                   localized
    rescue_residual_m: float = 0.05   # with the dense stage: a matching residual between max_residual_m and this
    #                                   (metres) is not rejected outright; the dense stage decides: ...
    rescue_dense_residual_m: float = 0.006  # ... it must keep its pose with a median point-to-plane residual under
    #                                   this (metres) ...
    rescue_min_overlap: float = 0.25  # ... and this fraction of the map samples associated
    verify: bool = False              # with the dense stage: one more render at the final pose, whose fresh 3D
    verify_fraction: float = 0.5      # pairs must agree with it (at least min_inliers and this fraction within
    #                                   solve.ransac_m): not localized else

    def validate(self) -> "AcceptConfig":
        if self.min_inliers < 4:
            raise ConfigError(f"min_inliers {self.min_inliers}", "FineConfig.accept.min_inliers", ">= 4")
        return self


@dataclass
class FineConfig(ConfigBase):
    """Settings of :class:`~iglnav_geo.localize.fine.FineLocalizer`: run-wide fields, then one config per step."""

    matcher: str = "orb"              # "orb" | "sift": the feature matcher
    matcher_options: dict = field(default_factory=dict)  # over FINE_MATCHER_DEFAULTS[matcher] (the matcher's
    #                                   keyword arguments)
    max_iterations: int = 8           # matching iterations at most (count)
    rematch_iterations: int = 2       # the dense stage disagrees with the matching pose: up to this many matching
    #                                   iterations from the dense pose, then the gates again (count; 0: not localized)
    rematch_keeps_matching: bool = True  # the rematch's matching pose passes its gates and the dense stage, within
    #                                   icp.max_move_* of it, disagrees only by the pairs' residual: localized at
    #                                   the matching pose (False: not localized)
    default_hfov_deg: float = 60.0    # goal camera unknown and no hint: start from this horizontal field of view
    #                                   (degrees)
    polish: bool = False              # photometric + depth polish at the end, kept only when it lowers the error
    baseline: bool = True             # also run PnP on the first matches (no re-rendering), reported beside
    backend: str = "auto"             # renderer backend (see iglnav_geo.render.rasterize)
    depth_mode: str = "surface"       # rendered depth: "surface" (the nearest disc) or the renderer's other modes
    seed: int = 0                     # seeds RANSAC, the factor subset, the matcher and the map samples
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    solve: SolveConfig = field(default_factory=SolveConfig)
    converge: ConvergeConfig = field(default_factory=ConvergeConfig)
    retry: RetryConfig = field(default_factory=RetryConfig)
    icp: IcpConfig = field(default_factory=IcpConfig)
    accept: AcceptConfig = field(default_factory=AcceptConfig)

    def __post_init__(self):
        # nested dicts (a to_dict() merged with overrides) become the step configs; old flat keys are refused there
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, dict) and f.name in STEP_CONFIGS:
                setattr(self, f.name, config_from_dict(STEP_CONFIGS[f.name], v, f"FineConfig.{f.name}"))

    def validate(self) -> "FineConfig":
        from iglnav_geo.localize.matching import MATCHERS

        if self.matcher not in MATCHERS:
            raise ConfigError(f"unknown matcher '{self.matcher}'", "FineConfig.matcher", f"one of {list(MATCHERS)}")
        if self.max_iterations < 1:
            raise ConfigError(f"max_iterations {self.max_iterations}", "FineConfig.max_iterations", ">= 1")
        if not self.default_hfov_deg > 0:
            raise ConfigError(f"default_hfov_deg is {self.default_hfov_deg}", "FineConfig.default_hfov_deg", "> 0")
        for name in STEP_CONFIGS:
            getattr(self, name).validate()
        return self

    @classmethod
    def from_dict(cls, d: Optional[dict], where: Optional[str] = None) -> "FineConfig":
        """The config a dict holds (e.g. a saved ``config.json``'s ``fine``), validated; a key of the earlier flat
        form raises :class:`ConfigError` saying where it moved."""
        check_moved_keys(d, where or "FineConfig")
        return super().from_dict(d, where)


STEP_CONFIGS = {"matching": MatchingConfig, "solve": SolveConfig, "converge": ConvergeConfig, "retry": RetryConfig,
                "icp": IcpConfig, "accept": AcceptConfig}

# the earlier flat FineConfig keys: new dotted place, or None when the option is gone (with why)
MOVED_KEYS: dict[str, Optional[str]] = {
    **{k: f"matching.{k}" for k in ("match_width", "n_viewpoints", "viewpoint_offset_m", "orbit_radius_m",
                                    "max_depth_jump_m", "min_alpha", "cull_margin", "depth_bias")},
    **{k: f"solve.{k}" for k in ("robust", "robust_k", "sigma_px", "sigma_depth_m", "ransac_m", "ransac_iterations",
                                 "max_factors", "pnp_px", "bootstrap_pnp")},
    **{k: f"converge.{k}" for k in ("converge_m", "converge_deg", "converge_2d_m", "converge_2d_deg",
                                    "handoff_min_inliers")},
    "icp_handoff_m": "converge.handoff_m", "icp_handoff_deg": "converge.handoff_deg",
    "icp_after": "converge.handoff_after",
    "retry_offset_m": "retry.offset_m", "retry_turn_deg": "retry.turn_deg", "retry_margin_deg": "retry.margin_deg",
    "icp": "icp.enabled", "dense_points": "icp.dense_points",
    **{f"icp_{k}": f"icp.{k}" for k in ("iterations", "stride", "sigma_m", "max_dist_m", "pair_weight",
                                        "pair_sigma_m", "rounds", "rerender_m", "min_overlap", "max_move_m",
                                        "max_move_deg", "max_pair_residual_m")},
    **{k: f"accept.{k}" for k in ("min_inliers", "max_residual_m", "max_reprojection_px", "rescue_residual_m",
                                  "rescue_dense_residual_m", "rescue_min_overlap", "verify", "verify_fraction")},
    "later_viewpoints": None, "icp_target": None, "icp_colour_weight": None, "icp_colour_sigma": None,
}
REMOVED_WHY = {"later_viewpoints": "every iteration renders matching.n_viewpoints views",
               "icp_target": "the dense stage always aligns to the map's disc centres",
               "icp_colour_weight": "the dense stage has no colour term",
               "icp_colour_sigma": "the dense stage has no colour term"}


def check_moved_keys(d, where: str = "FineConfig") -> None:
    """Raise :class:`ConfigError` for the first key of ``d`` that is an earlier flat FineConfig key (``icp`` only
    when it is not a nested mapping: ``icp.enabled`` moved under the step config of the same name)."""
    if not isinstance(d, dict):
        return
    for k, v in d.items():
        if k not in MOVED_KEYS or (k == "icp" and isinstance(v, dict)):
            continue
        new = MOVED_KEYS[k]
        if new is None:
            raise ConfigError(f"FineConfig key '{k}' was removed ({REMOVED_WHY[k]})", f"{where}.{k}",
                              "the config without it")
        sec, sub = new.split(".")
        raise ConfigError(f"FineConfig key '{k}' moved to '{new}'", f"{where}.{k}",
                          f'{{"{sec}": {{"{sub}": {v!r}}}}} in place of {{"{k}": {v!r}}}')

"""The goal estimator: where the goal camera is, from the goal photo, the agent's camera images and its Gaussian
map, apart from where the agent drives (:mod:`iglnav_geo.navigate.igl` holds the policy).

:class:`GoalEstimator` has four parts, each one method:
  - ``observe``: the raw camera image matched with the goal photo and solved by PnP on the image's own depth
    (:func:`pnp_from_observation`);
  - ``stopper``: the map rendered at a pose with the goal camera and matched with the goal photo (fires or not);
  - ``fine``: the fine stage from one or more start poses, a plausible and checked result a :class:`GoalFix`;
  - ``check``: the fix check, the map's render at a fix against the whole goal photo (grey-level NCC).
``at_hypothesis``, ``verify_candidates`` and ``refine`` compose them. Every method takes the agent's step (the
logs and the disagreement memory count in steps) and returns typed results (:class:`GoalFix`, :class:`FixCheck`);
no state leaks from one call into the next. A replay (``run-robot``) uses it on its own:
``GoalEstimator(IglConfig(), goal_image(goal), gaussian_map).fine([T0], floor_z, step)``.
"""
from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Callable, Optional

import numpy as np

from iglnav_geo.errors import ConfigError
from iglnav_geo.localize.matching import OrbMatcher, SiftMatcher
from iglnav_geo.navigate.targets import FixCheck, GoalFix

if TYPE_CHECKING:  # pragma: no cover
    from iglnav_geo.navigate.igl import IglConfig

TIMING_KEYS = ("stopper", "fine", "obs_pnp", "agree")
OBS_SIFT_CONTRAST = 0.02  # the observation matcher's SIFT contrast threshold (IglConfig.obs_sift_contrast when set)


def goal_image(goal):
    """The :class:`~iglnav_geo.localize.types.GoalImage` of an episode goal (or anything with ``rgb``, ``camera``
    and optionally ``depth``, ``hfov_hint``, ``episode_id``)."""
    from iglnav_geo.localize.types import GoalImage

    return GoalImage(rgb=goal.rgb, depth=getattr(goal, "depth", None), camera=goal.camera,
                     hfov_hint=getattr(goal, "hfov_hint", None), name=goal.episode_id or "goal")


class GoalEstimator:
    """Goal fixes for one goal photo on one (growing) map. ``config``: an
    :class:`~iglnav_geo.navigate.igl.IglConfig` (its stopper_tau, obs_*, fix_*, fine_fallback_inliers,
    max_roll_deg, goal_height_range_m, hypothesis_spacing_m, verify_candidates, refine_max_shift_m fields);
    ``gmap``: the Gaussian map (``len``, ``gaussians()``; None: nothing to render, every fix check passes);
    ``timing``: a dict of lists the seconds of each part are appended to (the agent's own)."""

    def __init__(self, config: "IglConfig", goal, gmap=None, seed: int = 0, timing: Optional[dict] = None):
        self.config = config
        self.goal = goal
        self.map = gmap
        self.seed = seed
        self.timing = timing if timing is not None else {}
        for k in TIMING_KEYS:
            self.timing.setdefault(k, [])
        self._matcher = None
        self.stopper_log: list = []
        self.fine_log: list = []
        self.obs_log: list = []
        self.agreement_log: list = []
        self.rendered_at: list = []  # XY of the observation PnP poses the stopper rendered at
        self.disagreed: list = []    # (XY, step) of goal fixes the map's render disagreed with (fix_min_ncc)

    # ------------------------------------------------------------------ parts
    def plausible(self, T: np.ndarray, floor_z: float) -> bool:
        """A goal camera estimate is kept only upright (roll within ``max_roll_deg``, image y down) and at a
        plausible height above the floor (a PnP that flips through a wall or lands metres away is not)."""
        c = self.config
        if not np.all(np.isfinite(T)):
            return False
        if c.max_roll_deg is not None:
            # roll: the camera's x axis out of the ground plane (an upright photo keeps it horizontal, y down)
            x_up, y_up = float(T[2, 0]), float(T[2, 1])
            if abs(x_up) > math.sin(math.radians(c.max_roll_deg)) or y_up > 0:
                return False
        if c.goal_height_range_m is None:
            return True
        lo, hi = c.goal_height_range_m
        return lo <= float(T[2, 3]) - floor_z <= hi

    def stopper(self, T_world_cam: np.ndarray, step: int, at: str = "agent") -> bool:
        """The stopper at ``T_world_cam`` (the goal camera's intrinsics): whether the map's render there matches
        the goal photo with at least ``stopper_tau`` inliers."""
        from iglnav_geo.localize.stopper import Stopper, StopperConfig

        t = time.perf_counter()
        dec = Stopper(self.map.gaussians(), StopperConfig(tau=self.config.stopper_tau)).check(self.goal, T_world_cam)
        self.timing["stopper"].append(time.perf_counter() - t)
        self.stopper_log.append({"step": step, "fire": bool(dec.fire), "inliers": int(dec.inliers),
                                 "matches": int(dec.matches), "at": at})
        return bool(dec.fire)

    def check(self, T: np.ndarray, source: str, step: int) -> FixCheck:
        """The dense check of a goal fix (``fix_min_ncc``): the map rendered at ``T`` against the whole goal photo.
        A fix within 0.5 m of one that disagreed is refused without rendering again for ``disagree_memory_steps``;
        with too little of the render covered by the map (``fix_min_coverage``) the fix stays."""
        c = self.config
        if c.fix_min_ncc is None or self.map is None or not len(self.map):
            return FixCheck(True)
        xy = np.asarray(T, dtype=np.float64)[:2, 3]
        mem = c.disagree_memory_steps
        if any(np.linalg.norm(xy - p) < 0.5 and (mem is None or step - k < mem) for p, k in self.disagreed):
            return FixCheck(False)
        from iglnav_geo.localize.stopper import dense_agreement

        t = time.perf_counter()
        a = dense_agreement(self.map.gaussians(), self.goal, T, c.fix_check_width)
        self.timing["agree"].append(time.perf_counter() - t)
        ok = a["ncc"] is None or a["coverage"] < c.fix_min_coverage or a["ncc"] >= c.fix_min_ncc
        self.agreement_log.append({"step": step, "source": source, "xy": xy.tolist(), "ok": bool(ok),
                                   "coverage": round(a["coverage"], 3),
                                   "ncc": None if a["ncc"] is None else round(a["ncc"], 3)})
        if not ok:
            self.disagreed.append((xy.copy(), step))
        return FixCheck(bool(ok), None if a["ncc"] is None else float(a["ncc"]))

    def checked_fix(self, T: np.ndarray, source: str, step: int, floor_z: Optional[float] = None,
                    confirmed: bool = True, inliers: int = 0) -> Optional[GoalFix]:
        """``T`` as a :class:`GoalFix` when plausible (``floor_z`` given) and the fix check keeps it, else None."""
        if floor_z is not None and not self.plausible(T, floor_z):
            return None
        chk = self.check(T, source, step)
        if not chk.ok:
            return None
        return GoalFix(T, "observation" if source == "hypothesis" else source, step, confirmed, chk.ncc, inliers)

    def fine(self, inits: list, floor_z: float, step: int) -> Optional[GoalFix]:
        """The fine stage from each pose of ``inits`` in turn until one localizes a plausible goal camera the fix
        check keeps; else the best one-shot PnP against the render (its 'baseline') with at least
        ``fine_fallback_inliers`` inliers, as a tentative fix."""
        from iglnav_geo.localize.fine import FineLocalizer

        t = time.perf_counter()
        fine = FineLocalizer(self.map.gaussians())
        best_base, fix = None, None
        for T0 in inits:
            r = fine.localize(self.goal, np.asarray(T0, dtype=np.float64))
            base = (r.info or {}).get("baseline") or {}
            self.fine_log.append({"step": step, "status": r.status, "confidence": float(r.confidence),
                                  "reason": r.reason, "seconds": float(r.seconds),
                                  "baseline_inliers": int(base.get("inliers", 0))})
            if r.localized:
                fix = self.checked_fix(np.asarray(r.T_world_cam), "fine", step, floor_z)
                if fix is not None:
                    break
            if base.get("T_world_cam") is not None and (best_base is None or base["inliers"] > best_base["inliers"]):
                best_base = base
        n = self.config.fine_fallback_inliers
        if fix is None and best_base is not None and n > 0 and best_base["inliers"] >= n:
            fix = self.checked_fix(np.asarray(best_base["T_world_cam"], dtype=np.float64), "fine-baseline", step,
                                   floor_z, confirmed=False)
        self.timing["fine"].append(time.perf_counter() - t)
        return fix

    def observe(self, frame, floor_z: float, step: int) -> tuple[Optional[np.ndarray], int]:
        """The camera image against the goal photo: ``(T_world_cam, PnP inliers)`` of a plausible PnP with at least
        ``min(obs_min_inliers, obs_hypothesis_inliers)`` inliers, else ``(None, 0)``."""
        c = self.config
        if self._matcher is None:
            self._matcher = observation_matcher(c.obs_matcher, c.obs_match_scale, seed=self.seed,
                                                sift_contrast=getattr(c, "obs_sift_contrast", None))
        t = time.perf_counter()
        least = min(c.obs_min_inliers, c.obs_hypothesis_inliers) if c.obs_hypothesis_inliers > 0 else \
            c.obs_min_inliers
        T, entry = pnp_from_observation(self._matcher, frame, self.goal, least)
        self.timing["obs_pnp"].append(time.perf_counter() - t)
        entry["step"] = step
        if entry["inliers"] >= c.obs_min_inliers:
            self.obs_log.append(entry)
        if T is not None and not self.plausible(T, floor_z):
            entry["rejected"] = "implausible height"
            return None, 0
        return T, entry.get("pnp_inliers", 0)

    # ------------------------------------------------------------------ compositions
    def at_hypothesis(self, T: np.ndarray, floor_z: float, step: int) -> Optional[GoalFix]:
        """A weak observation PnP as a pose to render at (the goal camera's intrinsics, the estimate's own height
        and pitch): the stopper there, then the fine stage from it when it fires (a tentative fix at the PnP pose
        when the fine stage does not localize). Poses within ``hypothesis_spacing_m`` of one already tried are
        skipped."""
        xy = np.asarray(T, dtype=np.float64)[:2, 3]
        if any(np.linalg.norm(xy - p) < self.config.hypothesis_spacing_m for p in self.rendered_at):
            return None
        self.rendered_at.append(xy.copy())
        if not self.stopper(T, step, at="hypothesis"):
            return None
        fix = self.fine([T], floor_z, step)
        if fix is not None:
            return fix
        return self.checked_fix(T, "hypothesis", step, confirmed=False)

    def verify_candidates(self, candidates: list, floor_z: float, step: int,
                          is_blocked: Callable[..., bool]) -> Optional[GoalFix]:
        """The stopper at the best ``verify_candidates`` coarse candidates' own poses (the map rendered where the
        search puts the goal camera, from wherever the agent stands); the first that fires starts the fine stage
        from its pose. Candidates where ``is_blocked(xy, goals_only=True)`` are skipped."""
        for cand in candidates[:self.config.verify_candidates]:
            T = np.asarray(cand.T_world_cam, dtype=np.float64)
            if is_blocked(T[:2, 3], goals_only=True):
                continue
            if self.stopper(T, step, at="candidate"):
                fix = self.fine([T], floor_z, step)
                if fix is not None:
                    return fix
        return None

    def refine(self, fix: GoalFix, source: Optional[str], step: int) -> tuple[Optional[GoalFix], dict]:
        """The fine stage once more from ``fix`` (on the final map of a replay): ``(the refined fix or None, its
        log entry)``; kept within ``refine_max_shift_m`` of ``fix``, with ``fix``'s check score (no new check)."""
        from iglnav_geo.localize.fine import FineLocalizer

        t = time.perf_counter()
        r = FineLocalizer(self.map.gaussians()).localize(self.goal, fix.T_world_cam)
        shift = float(np.linalg.norm(np.asarray(r.T_world_cam)[:3, 3] - fix.T_world_cam[:3, 3]))
        entry = {"step": step, "status": r.status, "confidence": float(r.confidence), "reason": r.reason,
                 "seconds": float(r.seconds), "from": source, "shift_m": shift, "final": True}
        self.fine_log.append(entry)
        self.timing["fine"].append(time.perf_counter() - t)
        if r.localized and shift <= self.config.refine_max_shift_m:
            entry["kept"] = True
            return GoalFix(r.T_world_cam, f"fine<-{source}", step, True, fix.ncc), entry
        return None, entry


def observation_matcher(kind: str = "sift", scale: float = 1.5, n_features: int = 3000, seed: int = 0,
                        sift_contrast: Optional[float] = None):
    """The matcher of raw observations against the goal photo: ``kind`` (orb | sift) at one angular resolution,
    ``sift_contrast`` SIFT's contrast threshold (None: :data:`OBS_SIFT_CONTRAST`), ``scale`` x the observation's
    (:class:`~iglnav_geo.localize.matching.ResolutionMatcher`; the goal photo's
    features are detected once, ``cache_side="b"``), with :class:`_ObservationPairs`'s putative matching (the same
    matches as :func:`~iglnav_geo.localize.matching.make_matcher`'s, an observation seen again is not matched
    again). The choice of SIFT at 1.5x is measured in docs/tuning.md."""
    from iglnav_geo.localize.matching import MATCHERS, ResolutionMatcher

    if kind not in OBSERVATION_MATCHERS:
        raise ConfigError(f"unknown matcher '{kind}'", "matcher", f"one of {', '.join(MATCHERS)}")
    kw = {"contrast_threshold": OBS_SIFT_CONTRAST if sift_contrast is None else float(sift_contrast)} \
        if kind == "sift" else {}
    return ResolutionMatcher(OBSERVATION_MATCHERS[kind](n_features=n_features, seed=seed, cache_side="b", **kw),
                             scale=scale)


class _ObservationPairs:
    """The putative matches of a keypoint matcher (a ``_CachedDetector``) the observation path needs, the same ones
    in less time: Lowe's ratio test and the mutual check on the descriptor distance arrays
    (``cv2.batchDistance``, which ``cv2.BFMatcher`` calls, without a Python object per match), and the last
    :attr:`pair_cache_size` image pairs' putative matches kept by their bytes (an agent that turns back and forth
    or stands against a wall sees the same observation again; the geometric check is run again, as before)."""

    pair_cache_size = 4

    def _putative(self, ga, gb, ma, mb):
        key = (_digest(ga, ma), _digest(gb, mb))
        cache = self.__dict__.setdefault("_pairs", {})
        hit = cache.get(key)
        if hit is None:
            hit = super()._putative(ga, gb, ma, mb)
            if len(cache) >= self.pair_cache_size:
                cache.pop(next(iter(cache)))
            cache[key] = hit
            return hit[0].copy(), hit[1].copy(), hit[2].copy(), {**hit[3], "pair_cached": False}
        return hit[0].copy(), hit[1].copy(), hit[2].copy(), {**hit[3], "pair_cached": True}

    def _ratio_mutual(self, da, db, ka, kb, norm):
        import cv2

        z = np.zeros((0, 2))
        if da is None or db is None or len(da) < 2 or len(db) < 2:
            return z, z.copy(), np.zeros(0)
        # the distance type cv2.BFMatcher uses for this norm (integer for Hamming)
        dtype = cv2.CV_32S if norm in (cv2.NORM_HAMMING, cv2.NORM_HAMMING2) else cv2.CV_32F
        d2, i2 = cv2.batchDistance(da, db, dtype, normType=norm, K=2)
        d2 = d2.astype(np.float32).astype(np.float64)  # DMatch.distance: float32, compared in Python floats
        fwd = d2[:, 0] < self.ratio * d2[:, 1]
        if not fwd.any():
            return z, z.copy(), np.zeros(0)
        qa, tb = np.flatnonzero(fwd), i2[fwd, 0].astype(np.int64)
        # mutual check: the nearest image-a descriptor of each image-b descriptor a forward match lands on
        ib_all = np.unique(tb)
        _, back = cv2.batchDistance(np.ascontiguousarray(db[ib_all]), da, dtype, normType=norm, K=1)
        keep = back[np.searchsorted(ib_all, tb), 0] == qa
        ia, ib = qa[keep], tb[keep]
        pa = cv2.KeyPoint_convert(ka).reshape(-1, 2)[ia].astype(np.float64).reshape(-1, 2)
        pb = cv2.KeyPoint_convert(kb).reshape(-1, 2)[ib].astype(np.float64).reshape(-1, 2)
        return pa, pb, d2[fwd, 0][keep]


class ObservationSiftMatcher(_ObservationPairs, SiftMatcher):
    """:class:`~iglnav_geo.localize.matching.SiftMatcher` with :class:`_ObservationPairs`."""


class ObservationOrbMatcher(_ObservationPairs, OrbMatcher):
    """:class:`~iglnav_geo.localize.matching.OrbMatcher` with :class:`_ObservationPairs`."""


OBSERVATION_MATCHERS = {"orb": ObservationOrbMatcher, "sift": ObservationSiftMatcher}


def _digest(grey: np.ndarray, mask) -> str:
    import hashlib

    h = hashlib.blake2b(grey.tobytes(), digest_size=16)
    h.update(repr(grey.shape).encode())
    if mask is not None:
        h.update(mask.tobytes())
    return h.hexdigest()


def lift_observation_pixels(frame, uv: np.ndarray, max_rel_jump: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """World points of observation pixels ``uv (N, 2)`` lifted with the frame's own depth at the nearest pixel
    (clipped one pixel inside the image): ``(points (M, 3), ok (N,))``, ``ok`` where the 3x3 neighbourhood is valid
    and spans less than ``max_rel_jump`` x the depth (a depth edge gives no point). The depth is
    :func:`~iglnav_geo.localize.views.sample_depth`'s relative edge test, the lifting
    :meth:`~iglnav_geo.geometry.camera.Camera.backproject`."""
    from iglnav_geo.localize.views import sample_depth

    cam = frame.camera
    ui = np.clip(np.rint(uv), 1, [cam.width - 2, cam.height - 2])
    z = sample_depth(frame.depth, ui, max_rel_jump=max_rel_jump)
    ok = z > 0
    T = np.asarray(frame.T_world_cam, dtype=np.float64)
    return cam.backproject(uv[ok], z[ok]) @ T[:3, :3].T + T[:3, 3], ok


def pnp_from_observation(matcher, frame, goal, min_inliers: int = 25, reprojection_px: float = 3.0,
                         min_inlier_ratio: float = 0.5) -> tuple[Optional[np.ndarray], dict]:
    """The goal camera from one raw observation, no map: ``matcher`` (:func:`observation_matcher`) matches the
    observation with the goal photo, each observation pixel is lifted with the observation's own depth
    (:func:`lift_observation_pixels`), then the project's PnP (:func:`~iglnav_geo.localize.pnp.solve_pnp`, EPnP in
    RANSAC at ``reprojection_px``, LM refinement on the inliers) in the goal camera's intrinsics; kept with at least
    ``min_inliers`` inliers that are at least ``min_inlier_ratio`` of the lifted matches.
    Returns ``(T_world_cam or None, {"matches", "inliers", "pnp_inliers"})``."""
    from iglnav_geo.localize.fine import goal_camera
    from iglnav_geo.localize.pnp import solve_pnp

    cam_g = goal_camera(goal)[0]
    m = matcher.match(frame.rgb, float(frame.camera.fx), goal.rgb, float(cam_g.fx))
    inl = np.asarray(m.inliers, dtype=bool) if len(m) else np.zeros(0, bool)
    entry = {"matches": int(len(m)), "inliers": int(inl.sum())}
    if inl.sum() < min_inliers or frame.depth is None or frame.T_world_cam is None:
        return None, entry
    uv_o, uv_g = np.asarray(m.uv_a)[inl], np.asarray(m.uv_b)[inl]
    pw, ok = lift_observation_pixels(frame, uv_o)
    if ok.sum() < min_inliers:
        return None, entry
    q = uv_g[ok].astype(np.float64)
    r = solve_pnp(q, pw, cam_g, float(reprojection_px), solver="epnp", iterations=1000, confidence=0.999)
    if r is None or r.n_inliers < min_inliers or r.n_inliers < min_inlier_ratio * len(q):
        return None, entry
    entry["pnp_inliers"] = r.n_inliers
    return r.T_world_cam, entry

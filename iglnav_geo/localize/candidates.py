"""The fine stage from the coarse searches' candidates (no initial pose): each candidate, best first, is a start;
the first localized answer ends the search. Two searches give candidates (:func:`searches_for`): the frustum kernel
(with goal depth, verified against it) and the view search (the photo against renders of the map's Gaussians);
the goal's own search first (depth: the frustum kernel; no depth: the view search), the other one only when each
of the first one's candidates failed (:func:`localize_searches`, which ``iglnav localize`` and ``eval-localization
--stage full`` both run). With ``geometry`` (off by default) and goal depth, each candidate is
first moved by registering the goal's depth to the map's surface around it
(:func:`~iglnav_geo.localize.global_reg.geometry_start`) and the fine stage runs from the registered pose, then
from the candidate itself when that is not localized.

A coarse candidate is a roll-0 pose on the search's 0.2 m voxels and its direction lattice: tens of centimetres
and 2-25 degrees off on the tuning segments' free-view goals, from where the fine stage's retry views localize
most goals. The other search runs only for a goal whose own candidates all failed, so it changes no goal the
first search localizes; its cost (the search, a lattice build per map for the view search, up to
``max_candidates`` more fine runs) falls on those goals alone. The registration moved a quarter of the candidates
there (fitness >= 0.3), mostly to within a few centimetres but also to 54 and 91 cm, and changed no goal's
outcome, at 1-2 s CPU per goal: off by default (docs/tuning.md, the fine stage's free-view section).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Callable, Optional

import numpy as np

from iglnav_geo.localize.types import FineResult, GoalImage


@dataclass
class CandidateConfig:
    """How the candidates are tried."""

    max_candidates: int = 3           # candidates tried per coarse search, best first (count)
    other_search: bool = True         # every candidate of the goal's own search failed: the other search's next
    same_m: float = 0.2               # a candidate within this (metres) ...
    same_deg: float = 10.0            # ... and this (degrees) of a start tried already is skipped
    geometry: bool = False            # with goal depth: each candidate first registered to the map (geometry_start)
    margin_deg: float = 25.0          # the registration's map points: the candidate's view widened by this (degrees)
    max_move_m: float = 1.5           # a registration moving the candidate further than this (metres) ...
    max_move_deg: float = 60.0        # ... or turning it more (degrees) is not used
    min_fitness: float = 0.3          # ... nor one with fewer goal points within its inlier distance (fraction)


def starts_of(localizer, goal: GoalImage, T0: np.ndarray, cfg: CandidateConfig) -> tuple[list, dict]:
    """The fine stage's starts for one candidate: ``([registered pose,] candidate)`` and the registration's
    numbers (empty without goal depth or camera, or with ``cfg.geometry`` off)."""
    if not cfg.geometry or goal.depth is None or goal.camera is None:
        return [T0], {}
    from iglnav_geo.localize.global_reg import geometry_start

    t0 = time.perf_counter()
    gs = geometry_start(localizer.g, np.asarray(goal.depth, np.float32), goal.camera, T0,
                        margin_deg=cfg.margin_deg, max_move_m=cfg.max_move_m, max_move_deg=cfg.max_move_deg,
                        min_fitness=cfg.min_fitness, seed=localizer.config.seed)
    reg = {"fitness": gs.fitness, "moved_m": gs.moved_m, "moved_deg": gs.moved_deg, "used": gs.T is not None,
           "reason": gs.reason, "seconds": time.perf_counter() - t0}
    return ([gs.T, T0] if gs.T is not None else [T0]), reg


def localize_candidates(localizer, goal: GoalImage, candidates: list, cfg: Optional[CandidateConfig] = None,
                        on_try: Optional[Callable] = None) -> tuple[Optional[FineResult], list[dict]]:
    """``(the first localized FineResult, else the last one tried or None without candidates; a row per fine
    run: candidate index, start, registration, status, reason, confidence, iterations, seconds)``.
    ``on_try(k, T_start, result)`` is called after every fine run (k counts the runs)."""
    cfg = cfg or CandidateConfig()
    tried: list = []
    best = None
    for c, T_c in enumerate(candidates[: cfg.max_candidates]):
        T_c = np.asarray(T_c, np.float64)
        starts, reg = starts_of(localizer, goal, T_c, cfg)
        for s, T0 in enumerate(starts):
            res = localizer.localize(goal, T0)
            if on_try is not None:
                on_try(len(tried), T0, res)
            tried.append({"candidate": c, "start": "registered" if s + 1 < len(starts) else "candidate",
                          "T_init": np.asarray(T0).tolist(), "registration": reg, "status": res.status,
                          "reason": res.reason, "confidence": res.confidence, "iterations": len(res.iterations),
                          "seconds": res.seconds})
            best = res
            if res.localized:
                return best, tried
    return best, tried


@dataclass
class SearchOutcome:
    """What :func:`localize_searches` found: the answer, every fine run, and the coarse searches that ran."""

    best: Optional[FineResult]        # the first localized result, else the first search's last one (None: no
    #                                   candidate anywhere)
    tried: list                       # a row per fine run (localize_candidates' rows + "search")
    runs: list                        # (search name, CoarseResult) per search that ran, in order
    best_row: Optional[dict] = None   # the row of ``best``


def searches_for(coarse, embedding: dict, goal: GoalImage, gaussians=None) -> list:
    """The coarse searches of ``goal`` in the order their candidates are tried, as ``(name, fn)`` with ``fn()``
    giving a :class:`~iglnav_geo.localize.coarse.CoarseResult`: with goal depth the frustum kernel (verified
    against the depth), then the view search of the photo; without depth the view search, then the frustum
    kernel. The view search needs the map's Gaussians (``gaussians``, or a zero-argument callable giving them)
    and ``coarse.config.view.enabled``; without them the frustum kernel alone."""
    frustum = ("frustum", lambda: coarse.search(embedding, goal))
    if gaussians is None or not coarse.config.view.enabled:
        return [frustum]
    view = ("view", lambda: coarse.view_search(embedding, goal, gaussians() if callable(gaussians) else gaussians))
    has_depth = goal.depth is not None and np.count_nonzero(np.asarray(goal.depth) > 0) > 0
    return [frustum, view] if has_depth else [view, frustum]


def _seen(T: np.ndarray, starts: list, cfg: CandidateConfig) -> bool:
    """``T`` within ``cfg.same_m`` / ``cfg.same_deg`` of a start already tried."""
    from iglnav_geo.geometry import se3

    for S in starts:
        dt, dr = se3.pose_error(T, S)
        if dt <= cfg.same_m and math.degrees(dr) <= cfg.same_deg:
            return True
    return False


def localize_searches(localizer, goal: GoalImage, searches: list, cfg: Optional[CandidateConfig] = None,
                      on_try: Optional[Callable] = None) -> SearchOutcome:
    """The fine stage from each search's candidates (:func:`searches_for`), the first ``cfg.max_candidates``
    of each not within ``same_m`` / ``same_deg`` of a start tried already, best first; the next search runs only
    when every candidate of the ones before failed (``cfg.other_search``; off: the first search alone)."""
    cfg = cfg or CandidateConfig()
    out = SearchOutcome(None, [], [])
    starts: list = []
    for name, fn in (searches if cfg.other_search else searches[:1]):
        res = fn()
        out.runs.append((name, res))
        cands = []
        for c in res.candidates:
            T = np.asarray(c.T_world_cam, np.float64)
            if len(cands) < cfg.max_candidates and not _seen(T, starts, cfg):
                cands.append(T)
        starts += cands
        n0 = len(out.tried)
        hook = None if on_try is None else (lambda k, T0, r: on_try(n0 + k, T0, r))
        best, tried = localize_candidates(localizer, goal, cands, replace(cfg, max_candidates=len(cands)), hook)
        out.tried += [{**t, "search": name} for t in tried]
        if best is not None and (out.best is None or best.localized):
            out.best, out.best_row = best, out.tried[-1]
        if best is not None and best.localized:
            break
    return out

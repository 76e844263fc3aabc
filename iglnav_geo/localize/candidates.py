"""The fine stage from the coarse search's candidates (no initial pose): each candidate, best first, is a start;
the first localized answer ends the search. With ``geometry`` (off by default) and goal depth, each candidate is
first moved by registering the goal's depth to the map's surface around it
(:func:`~iglnav_geo.localize.global_reg.geometry_start`) and the fine stage runs from the registered pose, then
from the candidate itself when that is not localized.

A coarse candidate is a roll-0 pose on the search's 0.2 m voxels and its direction lattice: tens of centimetres
and 2-25 degrees off on the tuning segments' free-view goals, from where the fine stage's retry views localize
most goals. The registration moved a quarter of the candidates there (fitness >= 0.3), mostly to within a few
centimetres but also to 54 and 91 cm, and changed no goal's outcome, at 1-2 s CPU per goal: off by default
(docs/tuning.md, the fine stage's free-view section).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from iglnav_geo.localize.types import FineResult, GoalImage


@dataclass
class CandidateConfig:
    """How the candidates are tried."""

    max_candidates: int = 3           # coarse candidates tried, best first (count)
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

"""The coarse search as the agents use it: S_a over the agent's map, its surviving locations as :class:`Target`
s, the best candidate as the endgame's answer, the best few as exploration's prior (paper Sec. 3.4, steps 2-3).

A location survives when its S_a peak stands ``sigma_a`` standard deviations above the mean score of the observed
cells (S_a's scale depends on the projection heads; a z-score does not).

A goal photo without depth, the map's Gaussians given (``run(..., gaussians=...)``): the coarse localizer's view
search answers (its candidates are poses whose view of the map looks like the photo, scored by NCC; no z-score).
Its best ``view_visits`` candidates scoring at least ``view_min_score`` become targets visited in turn, best
first (each looked around at, then given up when nothing matched); the best few of those scoring at least
``view_min_score`` (``view_prior_gate``; else whatever their score) are exploration's prior too.

A goal photo with depth and ``ranked`` (igl's ``depth_visits``): the depth search's own ranking (its verification)
decides instead of the z-score: its best ``view_visits`` candidates are goal camera poses visited in turn, best
first, as the view search's are.
"""
from __future__ import annotations

import time
from typing import Optional

import numpy as np

from iglnav_geo.navigate.targets import Target


class CoarseSearch:
    """One episode's coarse searches: ``run`` searches the map's embedding for the goal photo and returns the
    S_a target to go to (None: none survives). ``visits``: how many of the best candidates become targets in turn
    when none survives (``visit_candidates``; 0 where nothing could confirm a visit)."""

    def __init__(self, config, goal, visits: int = 0, timing: Optional[dict] = None, localizer=None,
                 ranked: bool = False):
        self.config = config
        self.goal = goal
        self.visits = int(visits)
        self.ranked = bool(ranked)       # the depth search's best candidates are visited best first (no z-score)
        self.timing = timing if timing is not None else {"coarse": []}
        self._localizer = localizer      # () -> CoarseLocalizer (the agent's, kept across episodes); None: own
        self._coarse = None
        self.last = None                 # the last search's result (candidates best first)
        self.last_bev_score = None       # (S_a (H, W), world XY of cell (0, 0)'s corner, cell size m)
        self.best_guess: Optional[np.ndarray] = None  # XY of the best candidate, surviving or not
        self.visit_pool: list = []       # the last search's best candidates left to visit (Targets)
        self.log: list = []

    @property
    def coarse(self):
        if self._coarse is None:
            if self._localizer is not None:
                self._coarse = self._localizer()
            else:
                from iglnav_geo.localize.coarse import CoarseLocalizer

                self._coarse = CoarseLocalizer(weights=self.config.coarse_weights)
        return self._coarse

    def run(self, embedding, nav, step: int, looking: bool, gaussians=None) -> Optional[Target]:
        """A search; ``looking``: the agent is looking around at its current target (kept until confirmed or
        given up, so no new target is returned). Sets the navigator's frontier prior when none survives.
        ``gaussians``: the map's Gaussians (or a callable giving them), for the view search of a goal without
        depth (None: the frustum kernel)."""
        t = time.perf_counter()
        if gaussians is None:
            res = self.coarse.search(embedding, self.goal)
        else:
            res = self.coarse.search(embedding, self.goal, gaussians=gaussians)
        self.timing["coarse"].append(time.perf_counter() - t)
        self.last = res
        sa = np.asarray(res.bev_score, dtype=np.float64)
        self.last_bev_score = (sa, bev_origin_world(res), res.cell_size)
        if (getattr(res, "info", None) or {}).get("goal_kind") == "view":
            return self._view(res, nav, step, looking)
        valid = sa > 0  # S_a is scaled to [0, 1], 0 where no candidate is valid
        if valid.sum() < 4 or not res.candidates:
            return None
        targets = self._targets(res, sa, valid, nav, step)
        if self.ranked:
            return self._ranked(targets, nav, step, looking)
        for tg in targets:
            if tg.z >= self.config.sigma_a:  # the paper's rule: the best surviving S_a location
                self.visit_pool = []
                if not looking:
                    self.log.append({"step": step, "xy": tg.xy.tolist(), "z": tg.z})
                    return tg
                return None
        if self.config.frontier_prior_weight > 0:
            top = self.config.frontier_prior_top
            nav.frontier_prior = np.array([tg.xy for tg in targets[:top]]) if targets else None
        self.visit_pool = [tg for tg in targets if tg.rank < self.visits]
        return None if looking else self.next_visit(nav, step)

    def _targets(self, res, sa: np.ndarray, valid: np.ndarray, nav, step: int) -> list[Target]:
        """The candidates not given up as Targets, best first (the best also the endgame's ``best_guess``)."""
        mu, sd = float(sa[valid].mean()), float(sa[valid].std())
        self.best_guess = np.array([res.candidates[0].x, res.candidates[0].y])
        z0 = (sa_at(res, sa, self.best_guess) - mu) / max(sd, 1e-9)
        self.log.append({"step": step, "xy": self.best_guess.tolist(), "z": float(z0), "best": True,
                         "candidates": [[round(float(cd.x), 3), round(float(cd.y), 3),
                                         round(float(getattr(cd, "score", float("nan"))), 4)]
                                        for cd in res.candidates[:5]]})
        out = []
        for rank, cand in enumerate(res.candidates):
            xy = np.array([cand.x, cand.y])
            z = (sa_at(res, sa, xy) - mu) / max(sd, 1e-9)
            if not nav.is_blocked(xy, goals_only=True):
                out.append(Target(xy, float(cand.yaw), float(z), np.asarray(cand.T_world_cam), rank))
        return out

    def _ranked(self, targets: list, nav, step: int, looking: bool) -> Optional[Target]:
        """The depth search's candidates by its own rank (best first; the z-score of S_a does not re-rank them):
        the best ``frontier_prior_top`` lean exploration, the best ``view_visits`` are goal camera poses visited in
        turn (as view candidates: faced at their yaw, looked at, given up within the visit budget)."""
        c = self.config
        if c.frontier_prior_weight > 0:
            nav.frontier_prior = np.array([tg.xy for tg in targets[:c.frontier_prior_top]]) if targets else None
        for tg in targets:
            tg.source = "view"
        self.visit_pool = [tg for tg in targets if tg.rank < c.view_visits]
        return None if looking else self.next_visit(nav, step)

    def _view(self, res, nav, step: int, looking: bool) -> Optional[Target]:
        """The view search's candidates (best first, scored by NCC): the best is the endgame's guess, the best
        ``frontier_prior_top`` not given up lean exploration, the best ``view_visits`` scoring at least
        ``view_min_score`` are the targets to visit in turn (``view_prior_gate``: only those scoring at least
        ``view_min_score`` lean exploration)."""
        c = self.config
        if not res.candidates:
            return None
        self.best_guess = np.array([res.candidates[0].x, res.candidates[0].y])
        out = []
        for rank, cand in enumerate(res.candidates):
            xy = np.array([cand.x, cand.y])
            if not nav.is_blocked(xy, goals_only=True):
                out.append(Target(xy, float(cand.yaw), float(cand.score), np.asarray(cand.T_world_cam), rank,
                                  "view"))
        self.log.append({"step": step, "xy": self.best_guess.tolist(), "score": float(res.candidates[0].score),
                         "best": True, "view": True, "left": len(out),
                         "candidates": [[round(float(cd.x), 3), round(float(cd.y), 3), round(float(cd.score), 4)]
                                        for cd in res.candidates]})
        floor = c.view_min_score if c.view_min_score is not None else -np.inf
        if c.frontier_prior_weight > 0:
            lean = [tg for tg in out if tg.z >= floor] if c.view_prior_gate else out
            nav.frontier_prior = np.array([tg.xy for tg in lean[:c.frontier_prior_top]]) if lean else None
        self.visit_pool = [tg for tg in out if tg.rank < c.view_visits and tg.z >= floor]
        return None if looking else self.next_visit(nav, step)

    def next_visit(self, nav, step: int) -> Optional[Target]:
        """The next target from the candidates left to visit, not given up: the best-scored view candidate, else
        the nearest reachable one (the pool empties once none is left)."""
        self.visit_pool = [tg for tg in self.visit_pool if not nav.is_blocked(tg.xy, goals_only=True)]
        if self.visit_pool and self.visit_pool[0].source == "view":
            k = 0  # best first: the view score ranks the goal's own view first more often than not
        else:
            k = nav.nearest_of(np.array([tg.xy for tg in self.visit_pool])) if self.visit_pool else None
        if k is None:
            self.visit_pool = []
            return None
        tg = self.visit_pool.pop(k)
        if tg.source != "view":
            tg.source = "visit"
        self.log.append({"step": step, "xy": tg.xy.tolist(), "z": tg.z, "visit": True})
        return tg


def sa_at(res, sa: np.ndarray, xy: np.ndarray) -> float:
    """S_a at world ``xy`` (the cell holding it on the embedding's aligned grid; 0 outside)."""
    p = np.asarray(res.T_align, dtype=np.float64) @ np.array([xy[0], xy[1], 0.0, 1.0])
    ij = np.floor((p[:2] - np.asarray(res.bev_origin)[:2]) / res.cell_size).astype(int)
    if not (0 <= ij[0] < sa.shape[0] and 0 <= ij[1] < sa.shape[1]):
        return 0.0
    return float(sa[ij[0], ij[1]])


def bev_origin_world(res) -> np.ndarray:
    """World XY of S_a cell (0, 0)'s corner (T_align is a rotation about z and a shift for z-up maps)."""
    Ti = np.linalg.inv(np.asarray(res.T_align, dtype=np.float64))
    p = Ti @ np.array([res.bev_origin[0], res.bev_origin[1], 0.0, 1.0])
    return p[:2]

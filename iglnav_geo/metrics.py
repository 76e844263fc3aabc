"""Navigation metrics as named measures with declared dependencies (after habitat-lab's measures).

``DistanceToGoal`` -> ``Success`` -> ``SPL`` (SPL needs Success, Success needs DistanceToGoal):

* DistanceToGoal: at the end of the episode, Euclidean in the ground plane (NRNS / free-view) or geodesic
  (Habitat ImageNav) from the agent to the goal position, metres.
* Success: 1 when DistanceToGoal < success distance (NRNS 1.0 m; Habitat 1.0 m by default, a parameter) and,
  where the protocol requires it, the agent called STOP; else 0.
* SPL = Success * l / max(l, p), l = geodesic start-goal distance, p = length of the path the agent travelled.

Pure maths: no simulator here. :func:`evaluate` runs the measures for one episode, :func:`aggregate` averages them
overall and by difficulty, path type and FOV split.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np


@dataclass
class EpisodeOutcome:
    """What a run of one episode produced, the measures' input."""

    final_position: np.ndarray  # (3,) or (2,)
    goal_position: np.ndarray  # (3,) or (2,)
    path_length: float  # metres travelled
    geodesic_start: float  # l: geodesic start-goal distance, metres
    stop_called: bool
    geodesic_to_goal: Optional[Callable[[np.ndarray], float]] = None  # xy -> geodesic metres (for "geodesic")
    info: dict = field(default_factory=dict)


class Measure:
    name: str = ""
    deps: tuple = ()

    def compute(self, outcome: EpisodeOutcome, values: dict) -> float:
        raise NotImplementedError


class DistanceToGoal(Measure):
    name = "distance_to_goal"

    def __init__(self, metric: str = "euclidean_xy"):
        if metric not in ("euclidean_xy", "geodesic"):
            raise ValueError(f"distance metric {metric!r}")
        self.metric = metric

    def compute(self, outcome: EpisodeOutcome, values: dict) -> float:
        a = np.asarray(outcome.final_position, dtype=np.float64)[:2]
        b = np.asarray(outcome.goal_position, dtype=np.float64)[:2]
        if self.metric == "euclidean_xy":
            return float(np.linalg.norm(a - b))
        if outcome.geodesic_to_goal is None:
            raise ValueError("geodesic DistanceToGoal needs outcome.geodesic_to_goal")
        return float(outcome.geodesic_to_goal(a))


class Success(Measure):
    name = "success"
    deps = ("distance_to_goal",)

    def __init__(self, success_distance: float = 1.0, stop_required: bool = False):
        self.success_distance = float(success_distance)
        self.stop_required = bool(stop_required)

    def compute(self, outcome: EpisodeOutcome, values: dict) -> float:
        if self.stop_required and not outcome.stop_called:
            return 0.0
        return float(values["distance_to_goal"] < self.success_distance)


class SPL(Measure):
    name = "spl"
    deps = ("success",)

    def compute(self, outcome: EpisodeOutcome, values: dict) -> float:
        return spl(values["success"], outcome.geodesic_start, outcome.path_length)


def spl(success: float, l: float, p: float) -> float:
    """Success weighted by path length: ``S * l / max(l, p)`` (0 when l is 0 and the agent did not succeed)."""
    if not success:
        return 0.0
    d = max(l, p)
    return float(success) * (l / d if d > 0 else 1.0)


def measures_for(protocol) -> list:
    """The measures of a :class:`~iglnav_geo.sim.protocols.Protocol` (duck-typed: success_metric, distance, STOP)."""
    return [DistanceToGoal(protocol.success_metric),
            Success(protocol.success_distance_m, protocol.stop_required), SPL()]


def evaluate(outcome: EpisodeOutcome, measures: Sequence[Measure]) -> dict:
    """Run ``measures`` in dependency order; returns ``{name: value}``."""
    values: dict = {}
    pending = list(measures)
    while pending:
        progressed = False
        for m in list(pending):
            if all(d in values for d in m.deps):
                values[m.name] = m.compute(outcome, values)
                pending.remove(m)
                progressed = True
        if not progressed:
            missing = {d for m in pending for d in m.deps if d not in values}
            raise ValueError(f"measures {[m.name for m in pending]} need {sorted(missing)}")
    return values


def _mean(xs) -> Optional[float]:
    xs = [float(x) for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return float(np.mean(xs)) if xs else None


def _block(rows: list) -> dict:
    return {"episodes": len(rows),
            "success_rate": _mean(r["success"] for r in rows),
            "spl": _mean(r["spl"] for r in rows),
            "distance_to_goal": _mean(r["distance_to_goal"] for r in rows)}


GROUPS = (("by_difficulty", "difficulty", ("easy", "medium", "hard")),
          ("by_path_type", "path_type", ("straight", "curved")),
          ("by_fov", "fov_split", None))


def aggregate(rows: Sequence[dict]) -> dict:
    """Summary over per-episode rows (each with success, spl, distance_to_goal, difficulty, path_type, fov_split).

    ``{"episodes", "success_rate", "spl", "distance_to_goal", "by_difficulty": {easy|medium|hard: {...}},
    "by_path_type": {...}, "by_fov": {...}}``; every named bin appears (with 0 episodes and null rates when empty).
    """
    rows = list(rows)
    out = _block(rows)
    for key, field_, names in GROUPS:
        present = sorted({r.get(field_) for r in rows if r.get(field_) is not None})
        order = list(names) + [n for n in present if n not in names] if names else present
        out[key] = {n: _block([r for r in rows if r.get(field_) == n]) for n in order}
    return out

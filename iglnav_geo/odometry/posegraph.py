"""Keyframe pose graph in GTSAM: ``Pose3`` nodes, odometry and loop ``BetweenFactorPose3`` factors (loops behind a
Huber kernel), batch Levenberg-Marquardt on closure. A redescending kernel (Cauchy) would ignore a wrong closure,
but from a drifted start it ignores the right ones too (measured in tests/test_slam.py); so the robust step is
explicit: after optimising, the loop that disagrees most with the optimised poses beyond ``max_loop_residual_*`` is
dropped and the graph re-optimised, until every remaining loop agrees.

``window``: only the newest ``window`` nodes move (with the older nodes their edges reach, held fixed); the rest of
the graph is left out, so an optimisation's time and memory stay bounded on a long run (a correction older than the
window is not propagated back: the map of the distant past stays where it was).

Poses enter and leave as 4x4 ``T_world_cam`` numpy arrays; tangent sigmas are given as ``(rotation rad,
translation m)`` (gtsam orders a Pose3 tangent rotation first).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np


CHECKED = ("loop", "dense")  # edge kinds whose residual after optimising is checked (the worst dropped)


@dataclass
class Edge:
    i: int
    j: int
    T_ij: np.ndarray          # (4, 4) measured T_i^-1 T_j
    sigma_rot: float
    sigma_trans: float
    kind: str = "odometry"    # "odometry" | "prior" | "loop" | "dense" (checked like loops: see CHECKED)
    robust: bool = False


@dataclass
class PoseGraph:
    """Nodes are keyframe ids ``0..n-1``; node 0 is held by a tight prior (the map's gauge)."""

    kernel: str = "huber"       # robust kernel of the loop factors: "huber" or "cauchy" (redescending)
    kernel_k: float = 5.0              # whitened residual where the Huber kernel turns linear
    max_loop_residual_m: float = 0.05    # after optimising, a loop this far off its measurement is rejected ...
    max_loop_residual_rad: float = 0.05  # ... (the worst first), and the graph re-optimised without it
    window: Optional[int] = None         # newest nodes optimised (None: all; see the module docstring)
    poses: list = field(default_factory=list)   # current estimates, (4, 4) each
    edges: list = field(default_factory=list)

    def add_node(self, T_world_cam: np.ndarray) -> int:
        self.poses.append(np.asarray(T_world_cam, np.float64).copy())
        return len(self.poses) - 1

    def add_edge(self, i: int, j: int, T_ij: np.ndarray, sigma_rot: float, sigma_trans: float,
                 kind: str = "odometry", robust: bool = False) -> None:
        self.edges.append(Edge(int(i), int(j), np.asarray(T_ij, np.float64).copy(), float(sigma_rot),
                               float(sigma_trans), kind, robust))

    @property
    def n_loops(self) -> int:
        return sum(e.kind == "loop" for e in self.edges)

    def optimize(self, max_iterations: int = 50, max_rejections: int = 5) -> dict:
        """Batch Levenberg-Marquardt over all nodes, rejecting inconsistent loops (see the module docstring);
        updates ``poses``. Returns the errors before and after, the rejected loops and, per kept loop edge, its
        residual after (metres, radians)."""
        init = [P.copy() for P in self.poses]
        rejected = []
        for _ in range(max_rejections + 1):
            self.poses = [P.copy() for P in init]
            rep = self._optimize_once(max_iterations)
            bad = [(max(lp["residual_m"] / self.max_loop_residual_m, lp["residual_rad"] / self.max_loop_residual_rad),
                    k) for k, lp in enumerate(rep["loops"])]
            bad = [b for b in bad if b[0] > 1.0]
            if not bad:
                break
            worst = rep["loops"][max(bad)[1]]
            rejected.append(worst)
            self.edges = [e for e in self.edges
                          if not (e.kind == worst["kind"] and (e.i, e.j) == (worst["i"], worst["j"]))]
        rep["rejected_loops"] = rejected
        return rep

    def _optimize_once(self, max_iterations: int) -> dict:
        import gtsam

        from iglnav_geo.geometry.se3 import rotation_angle

        n = len(self.poses)
        first = 0 if not self.window else max(0, n - int(self.window))   # nodes below `first` are held
        edges = [e for e in self.edges if max(e.i, e.j) >= first]
        used = sorted({k for e in edges for k in (e.i, e.j)} | set(range(first, n)))
        held = [0] if first == 0 else [k for k in used if k < first]
        graph = gtsam.NonlinearFactorGraph()
        init = gtsam.Values()
        for k in used:
            init.insert(k, gtsam.Pose3(self.poses[k]))
        fixed = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
        for k in held:
            graph.add(gtsam.PriorFactorPose3(k, gtsam.Pose3(self.poses[k]), fixed))
        for e in edges:
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([e.sigma_rot] * 3 + [e.sigma_trans] * 3))
            if e.robust:
                est = gtsam.noiseModel.mEstimator
                m = (est.Cauchy if self.kernel == "cauchy" else est.Huber).Create(self.kernel_k)
                noise = gtsam.noiseModel.Robust.Create(m, noise)
            graph.add(gtsam.BetweenFactorPose3(e.i, e.j, gtsam.Pose3(e.T_ij), noise))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(int(max_iterations))
        err0 = graph.error(init)
        result = gtsam.LevenbergMarquardtOptimizer(graph, init, params).optimize()
        err1 = graph.error(result)
        for k in range(first, n):
            self.poses[k] = result.atPose3(k).matrix()
        loops = []
        for e in edges:
            if e.kind not in CHECKED:
                continue
            R = np.linalg.inv(e.T_ij) @ np.linalg.inv(self.poses[e.i]) @ self.poses[e.j]
            loops.append({"i": e.i, "j": e.j, "kind": e.kind, "residual_m": float(np.linalg.norm(R[:3, 3])),
                          "residual_rad": float(rotation_angle(R[:3, :3]))})
        return {"error_before": float(err0), "error_after": float(err1), "nodes": len(used), "held": len(held),
                "edges": len(edges), "loops": loops}


def relative(Ta: np.ndarray, Tb: np.ndarray) -> np.ndarray:
    """``Ta^-1 Tb`` for 4x4 poses."""
    return np.linalg.inv(Ta) @ Tb


def pose_delta(T_old: np.ndarray, T_new: np.ndarray) -> np.ndarray:
    """The world-frame correction ``D`` with ``T_new = D T_old``."""
    return np.asarray(T_new) @ np.linalg.inv(T_old)

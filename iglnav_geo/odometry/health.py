"""Tracking health: per-frame measures that say when odometry is degraded or lost instead of drifting silently.

Measures (each a named number in :class:`FrameHealth`):
- ``n_points``: points left for registration after range filter and voxelisation (too few: lost).
- ``overlap``: fraction of the registered points that fall in space already seen (coarse voxels of the map);
  low after a jump, a fast motion or a view of new space.
- ``conditioning``: how well the depth geometry constrains all six degrees of freedom: the smallest over the
  largest eigenvalue of the point-to-plane information (translation part, and rotation part about the centroid),
  from normals of the organised depth grid (after Zhang et al., "On degeneracy of optimization-based state
  estimation", ICRA 2016). A single wall or a corridor gives ~0; a room corner ~0.3.
- ``deviation_m`` / ``deviation_rad``: how far the result is from the constant-velocity prediction (a jerk, or ICP
  sliding).
- ``speed_mps`` / ``turn_rate_rps``: motion over the frame interval (filled in by the runner, which knows the times).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Optional

import numpy as np

from iglnav_geo.config import ConfigBase


@dataclass
class HealthConfig(ConfigBase):
    """Per-frame tracking health: each check marks a frame "degraded" or "lost" with a named reason."""

    min_points: int = 150           # fewer source points than this: lost (nothing to register)
    warn_points: int = 600          # fewer than this: degraded
    min_overlap: float = 0.6        # fraction of registered points in already-seen space below this: degraded
    lost_overlap: float = 0.25      # ... below this: lost
    min_conditioning: float = 0.03  # weakest / strongest geometric constraint below this: degraded ("weak_geometry")
    max_deviation_m: float = 0.05   # correction of the motion prediction above this, metres: degraded
    max_deviation_rad: float = 0.1  # ... above this, radians: degraded
    max_speed_mps: float = 1.5      # faster than a hand-held camera / indoor robot moves, metres per second
    max_turn_rate_rps: float = 2.5  # turning faster than this, radians per second
    normal_stride: int = 4          # pixel subsampling of the normals of the conditioning check


@dataclass
class FrameHealth:
    status: str = "ok"             # "ok" | "degraded" | "lost"
    reasons: list = field(default_factory=list)
    n_points: int = 0
    overlap: float = 1.0
    conditioning: Optional[float] = None
    deviation_m: float = 0.0
    deviation_rad: float = 0.0
    speed_mps: Optional[float] = None
    turn_rate_rps: Optional[float] = None
    source: str = "kiss-icp"       # which method gave this frame's pose

    def flag(self, reason: str, status: str) -> None:
        if reason not in self.reasons:
            self.reasons.append(reason)
        order = {"ok": 0, "degraded": 1, "lost": 2}
        if order[status] > order[self.status]:
            self.status = status

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def weak_geometry(self) -> bool:
        return "weak_geometry" in self.reasons or "few_points" in self.reasons

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def assess(cls, hc: HealthConfig, n_points: int, overlap: float, conditioning: Optional[float],
               deviation: np.ndarray, first: bool = False, source: str = "kiss-icp") -> "FrameHealth":
        from iglnav_geo.geometry.se3 import rotation_angle

        h = cls(n_points=int(n_points), overlap=float(overlap),
                conditioning=None if conditioning is None else float(conditioning),
                deviation_m=float(np.linalg.norm(deviation[:3, 3])),
                deviation_rad=float(rotation_angle(deviation[:3, :3])), source=source)
        if n_points < hc.min_points:
            h.flag("few_points", "lost")
        elif n_points < hc.warn_points:
            h.flag("few_points", "degraded")
        if conditioning is not None and conditioning < hc.min_conditioning:
            h.flag("weak_geometry", "degraded")
        if first:
            return h
        if overlap < hc.lost_overlap:
            h.flag("low_overlap", "lost")
        elif overlap < hc.min_overlap:
            h.flag("low_overlap", "degraded")
        if h.deviation_m > hc.max_deviation_m or h.deviation_rad > hc.max_deviation_rad:
            h.flag("motion_jump", "degraded")
        return h

    def add_motion(self, hc: HealthConfig, step_m: float, step_rad: float, dt: float) -> None:
        if not dt > 0:
            return
        self.speed_mps = float(step_m / dt)
        self.turn_rate_rps = float(step_rad / dt)
        if self.speed_mps > hc.max_speed_mps or self.turn_rate_rps > hc.max_turn_rate_rps:
            self.flag("fast_motion", "degraded")


def geometry_conditioning(grid: np.ndarray, stride: int = 4, max_rel_jump: float = 0.05) -> float:
    """Weakest-over-strongest constraint of point-to-plane alignment on an organised ``(h, w, 3)`` point grid
    (NaN = invalid): ``min(ratio_translation, ratio_rotation)`` in [0, 1]; 0 when there are too few normals."""
    P = np.asarray(grid, dtype=np.float64)[::stride, ::stride]
    if P.shape[0] < 3 or P.shape[1] < 3:
        return 0.0
    dx = P[1:-1, 2:] - P[1:-1, :-2]
    dy = P[2:, 1:-1] - P[:-2, 1:-1]
    c = P[1:-1, 1:-1]
    n = np.cross(dx, dy)
    z = c[..., 2]
    ok = np.isfinite(n).all(-1) & (np.abs(dx[..., 2]) < max_rel_jump * z * stride) \
        & (np.abs(dy[..., 2]) < max_rel_jump * z * stride)
    n, c = n[ok], c[ok]
    if len(n) < 30:
        return 0.0
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    Ht = n.T @ n / len(n)
    r = c - c.mean(0)
    m = np.cross(r, n) / np.sqrt((r**2).sum(1).mean())
    Hr = m.T @ m / len(m)
    et = np.linalg.eigvalsh(Ht)
    er = np.linalg.eigvalsh(Hr)
    return float(min(et[0] / max(et[-1], 1e-12), er[0] / max(er[-1], 1e-12)))

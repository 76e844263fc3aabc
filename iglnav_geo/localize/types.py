"""What the localization stages exchange (a contract between coarse, fine, the navigator and the CLI).

All poses are ``T_world_cam`` (4x4 float64, camera-to-world, OpenCV camera axes) in the MAP's world frame (the
frame of ``trajectory.txt``), never in the gravity-aligned grid frame; stages convert with the embedding's
``T_align`` inside. Angles are radians.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import numpy as np

from iglnav_geo.data.goal import GoalImage  # part of this contract; defined in the data layer

__all__ = ["GoalImage", "PoseCandidate", "CoarseResult", "FineResult"]


@dataclass
class PoseCandidate:
    """One coarse hypothesis: position (world), pitch and yaw of the viewing direction (roll 0), and its score.
    ``pitch = asin(d_z)``, ``yaw = atan2(d_y, d_x)`` of the optical axis ``d`` in the gravity-aligned frame."""

    x: float
    y: float
    z: float
    pitch: float
    yaw: float
    score: float
    T_world_cam: np.ndarray  # (4, 4) the same pose as a roll-0 camera-to-world matrix in the map's world

    def to_dict(self) -> dict:
        return {"x": self.x, "y": self.y, "z": self.z, "pitch": self.pitch, "yaw": self.yaw, "score": self.score,
                "T_world_cam": np.asarray(self.T_world_cam, float).tolist()}


@dataclass
class CoarseResult:
    """Output of the coarse search.

    candidates: top-k after non-maximum suppression, best first.
    bev_score:  (X, Y) float32 score map S_a (max over height and direction) on the embedding's grid:
                cell (i, j) covers aligned-frame x in origin[0] + cell_size * [i, i+1), y likewise.
    """

    candidates: list[PoseCandidate]
    bev_score: np.ndarray
    bev_origin: np.ndarray       # (2,) aligned-frame x, y of the corner of cell (0, 0)
    cell_size: float
    T_align: np.ndarray          # (4, 4) world -> aligned (as in embedding.npz)
    seconds: float = 0.0
    info: dict = field(default_factory=dict)


@dataclass
class FineResult:
    """Output of the fine stage. ``status`` is "localized" or "not_localized" (then ``reason`` says why and
    ``T_world_cam`` is the best guess, not to be trusted)."""

    status: str
    T_world_cam: np.ndarray
    confidence: float
    reason: str = ""
    iterations: list = field(default_factory=list)   # per iteration: a fine_steps.IterationRecord (.to_dict())
    seconds: float = 0.0
    info: dict = field(default_factory=dict)

    @property
    def localized(self) -> bool:
        return self.status == "localized"

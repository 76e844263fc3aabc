"""What the IGL agents aim at: a coarse-search location (:class:`Target`) and a goal camera estimate
(:class:`GoalFix`), typed so that a phase of the agent reads fields, not tuple positions."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass
class Target:
    """A location of the coarse search's BEV score S_a the agent visits (paper Sec. 3.4, step 3)."""

    xy: np.ndarray            # (2,) world XY of the candidate, metres
    yaw: float                # the candidate's viewing yaw, radians (the agent turns to it on arrival)
    z: float                  # the candidate's S_a z-score over the search's valid cells (a view candidate: its
    #                           view search score, an NCC)
    T_world_cam: np.ndarray   # (4, 4) the candidate's goal camera pose (a start of the fine stage)
    rank: int                 # the candidate's rank in its search, 0 = best
    source: str = "coarse"    # "coarse": above sigma_a; "visit": one of the best candidates visited in turn;
    #                           "view": one of the view search's best (a goal without depth), visited in turn


@dataclass
class FixCheck:
    """The dense check of a goal fix: the map rendered at it against the whole goal photo."""

    ok: bool                       # the fix is kept
    ncc: Optional[float] = None    # grey-level NCC of the render and the photo (None: not rendered / no overlap)


@dataclass
class GoalFix:
    """A goal camera estimate the agent drives to."""

    T_world_cam: np.ndarray    # (4, 4) the goal camera in the world, OpenCV convention
    source: str                # "observation" | "fine" | "fine-baseline" | "fine<-SOURCE" (refined at the end)
    step: int                  # agent step at which it was found
    confirmed: bool = True     # False: tentative, looked at from its spot (confirm_steps) before STOP
    ncc: Optional[float] = None  # the fix check's NCC (None: not rendered)
    inliers: int = 0           # PnP inliers of an observation fix (0 for the others)
    rechecked: bool = False    # the fix check ran again at the fix's spot (a weak fix, before STOP)

    def __post_init__(self):
        self.T_world_cam = np.asarray(self.T_world_cam, dtype=np.float64)

    @property
    def xy(self) -> np.ndarray:
        """(2,) world XY of the goal camera, metres (a copy)."""
        return self.T_world_cam[:2, 3].copy()

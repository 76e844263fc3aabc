"""A goal photo as a user, a dataset reader or an episode hands it over (what the localization stages take).

It lives in the data layer so that readers can build goals without importing the localization stages;
:mod:`iglnav_geo.localize.types` re-exports it as part of the stages' contract.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from iglnav_geo.geometry.camera import Camera


@dataclass
class GoalImage:
    """The goal photo as a user or an episode hands it over.

    rgb:    (H, W, 3) uint8.
    depth:  (H, W) float32 metres, 0 = invalid, or None (no goal depth).
    camera: intrinsics of the photo, or None when unknown; then ``hfov_hint`` (radians) may say roughly.
    """

    rgb: np.ndarray
    depth: Optional[np.ndarray] = None
    camera: Optional[Camera] = None
    hfov_hint: Optional[float] = None
    name: str = "goal"

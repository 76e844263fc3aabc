"""The discrete actions and their nominal motion: what the agents emit, what odometry takes as a motion prior."""
from __future__ import annotations

import math

import numpy as np

from iglnav_geo.geometry.se3 import make_pose, so3_exp

ACTIONS = ("move_forward", "turn_left", "turn_right", "stop")
MOTIONS = ("move_forward", "turn_left", "turn_right")


def action_motion(action: str, forward_m: float, turn_rad: float) -> np.ndarray:
    """The nominal camera motion ``T_prev_cur`` of a discrete action (OpenCV camera: forward +z, yaw about -y)."""
    if action == "move_forward":
        return make_pose(np.eye(3), [0.0, 0.0, forward_m])
    if action in ("turn_left", "turn_right"):
        a = turn_rad if action == "turn_left" else -turn_rad
        return make_pose(so3_exp([0.0, -a, 0.0]), np.zeros(3))  # left = counter-clockwise seen from above
    return np.eye(4)


def wrap_angle(a: float) -> float:
    """``a`` (radians) wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi

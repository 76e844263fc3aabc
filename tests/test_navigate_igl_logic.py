"""igl's goal-fix checks, without a simulator: a goal camera estimate must be upright (roll within max_roll_deg,
image y pointing down) and at a plausible height above the floor; the checks switch off for hand-held replays."""
from __future__ import annotations

import math

import numpy as np
import pytest

from iglnav_geo.geometry.se3 import make_pose, so3_exp


def _camera(yaw: float, pitch: float, roll: float, z: float) -> np.ndarray:
    """OpenCV camera (x right, y down, z forward) at height z, looking along yaw, tilted up by pitch, rolled."""
    f = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), math.sin(pitch)])
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    R = np.stack([r, d, f], 1)
    R = R @ so3_exp(np.array([0.0, 0.0, roll]))
    return make_pose(R, [1.0, 2.0, z])


@pytest.fixture
def agent():
    from iglnav_geo.navigate.igl import IglAgent
    from iglnav_geo.sim.protocols import get_protocol

    return IglAgent(get_protocol("freeview-wide"), use_coarse=False, use_stopper=False, use_fine=False)


def test_upright_goal_cameras_at_free_view_heights_are_plausible(agent):
    for pitch in (-40, 0, 40):
        for h in (0.5, 1.25, 2.0):
            assert agent._plausible(_camera(0.7, math.radians(pitch), 0.0, h), floor_z=0.0), (pitch, h)
    assert agent._plausible(_camera(0.7, 0.0, math.radians(15), 1.0), floor_z=0.0)


def test_rolled_upside_down_or_misplaced_estimates_are_rejected(agent):
    assert not agent._plausible(_camera(0.7, 0.0, math.radians(30), 1.0), floor_z=0.0)
    assert not agent._plausible(_camera(0.7, 0.0, math.pi, 1.0), floor_z=0.0)      # upside down
    assert not agent._plausible(_camera(0.7, 0.0, 0.0, 3.5), floor_z=0.0)          # above the ceiling
    assert not agent._plausible(_camera(0.7, 0.0, 0.0, -0.3), floor_z=0.0)         # under the floor
    assert agent._plausible(_camera(0.7, 0.0, 0.0, 0.7), floor_z=-0.5)            # the floor's own height
    T = _camera(0.7, 0.0, 0.0, 1.0)
    T[0, 3] = np.nan
    assert not agent._plausible(T, floor_z=0.0)


def test_hand_held_replays_switch_the_checks_off():
    from iglnav_geo.navigate.igl import IglAgent
    from iglnav_geo.sim.protocols import get_protocol

    a = IglAgent(get_protocol("nrns"), goal_height_range_m=None, max_roll_deg=None)
    assert a._plausible(_camera(0.7, 0.0, math.radians(60), 5.0), floor_z=0.0)

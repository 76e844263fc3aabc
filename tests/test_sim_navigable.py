from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.errors import SceneError
from iglnav_geo.sim.navigable import build_navgrid
from tests._simscenes import box_room


def test_box_room_navigable_area_matches_the_eroded_floor():
    g = build_navgrid(box_room(4.0, 3.0), agent_radius=0.2, agent_height=1.5, cell=0.05)
    area = g.navigable.sum() * g.cell**2
    assert area == pytest.approx((4.0 - 0.4) * (3.0 - 0.4), rel=0.08)
    assert g.floor_z == pytest.approx(0.0, abs=1e-6)
    assert g.is_navigable(np.array([2.0, 1.5])) and not g.is_navigable(np.array([0.1, 1.5]))
    assert g.n_components == 1


def test_geodesic_goes_around_the_wall():
    """Wall at x = 2 from y = 0 to 3 (room 4 x 4): from (1, 1) to (3, 1) the shortest way passes the wall end
    (2, 3) with clearance r: length ~ 2 * hypot(1, 2 + r) (a little more for the rounded corner)."""
    r = 0.1
    g = build_navgrid(box_room(4.0, 4.0, inner_wall=True), agent_radius=r, agent_height=1.5, cell=0.05)
    f = g.geodesic(np.array([3.0, 1.0]))
    d = float(f.at(np.array([1.0, 1.0])))
    lower = 2 * np.hypot(1.0, 2.0 + r)
    assert lower - 0.05 < d < lower + 0.25
    # near the goal the field is the Euclidean distance (open space)
    assert float(f.at(np.array([3.0, 1.8]))) == pytest.approx(0.8, abs=0.03)
    path = f.grid_path(np.array([1.0, 1.0]))
    assert np.allclose(path[-1], [3.0, 1.0]) and path[:, 1].max() > 3.0  # passes above the wall's end


def test_unreachable_cells_are_inf():
    g = build_navgrid(box_room(4.0, 4.0, inner_wall=True), agent_radius=0.1, agent_height=1.5)
    f = g.geodesic(np.array([-3.0, -3.0]))  # outside the building
    assert not f.reachable(np.array([1.0, 1.0]))


def test_scene_without_floor_is_a_scene_error():
    with pytest.raises(SceneError, match="navigable floor"):
        build_navgrid(box_room(4.0, 4.0, floor=False), agent_radius=0.1, agent_height=1.5)


def test_low_table_blocks_headroom():
    from iglnav_geo.sim.scenes import Scene

    room = box_room(4.0, 4.0)
    # a table top (horizontal quad at 0.75 m) over [1.5, 2.5]^2, no legs
    V = np.vstack([room.vertices, [[1.5, 1.5, 0.75], [2.5, 1.5, 0.75], [2.5, 2.5, 0.75], [1.5, 2.5, 0.75]]])
    n = len(room.vertices)
    F = np.vstack([room.triangles, [[n, n + 1, n + 2], [n, n + 2, n + 3]]])
    g = build_navgrid(Scene("table", V, F), agent_radius=0.1, agent_height=1.5)
    assert not g.is_navigable(np.array([2.0, 2.0])) and g.is_navigable(np.array([1.0, 1.0]))
    g_low = build_navgrid(Scene("table", V, F), agent_radius=0.1, agent_height=0.6)  # a short robot fits under
    assert g_low.is_navigable(np.array([2.0, 2.0]))

"""The navigator's fast paths against their slow references, bitwise: the occupancy's ray kernel, the planning
grid and geodesic field caches, the look-ahead on a path cut at the look-ahead, the explored box."""
import math
import os

import numpy as np
import pytest

from iglnav_geo.geometry.camera import Camera
from iglnav_geo.navigate.grid import NavGrid, lookahead_waypoint
from iglnav_geo.navigate.occupancy import OccupancyConfig, OccupancyMap
from iglnav_geo.navigate.planner import FMMPlanner, PlannerConfig, plan_grid


def _room_depth(cam: Camera, rng, wall_m: float) -> np.ndarray:
    """A depth image of a box room seen from its middle, with noise and holes."""
    v, u = np.mgrid[0:cam.height, 0:cam.width]
    ray_y = (v - cam.cy) / cam.fy
    d = np.full((cam.height, cam.width), wall_m, np.float32) * (1 + 0.3 * np.sin(u / 17.0)).astype(np.float32)
    floor = ray_y > 0.05
    d[floor] = np.minimum(d[floor], (1.25 / ray_y[floor]).astype(np.float32))
    d *= (1 + 0.01 * rng.standard_normal(d.shape)).astype(np.float32)
    d[rng.random(d.shape) < 0.05] = 0.0
    return d


def _pose(x: float, y: float, yaw: float) -> np.ndarray:
    """Camera-to-world of a forward-looking camera 1.25 m above the floor (z up, image y down)."""
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[s, 0.0, c], [-c, 0.0, s], [0.0, -1.0, 0.0]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [x, y, 1.25]
    return T


def test_occupancy_ray_kernel_marks_the_cells_of_the_numpy_reference(monkeypatch):
    import iglnav_geo.navigate.occupancy as occupancy

    cam = Camera.from_hfov(160, 120, math.radians(120))
    rng = np.random.default_rng(3)
    frames = [(_room_depth(cam, rng, 2.0 + k), _pose(0.3 * k, -0.2 * k, 0.7 * k)) for k in range(6)]
    maps = []
    for fast in (True, False):
        if not fast:
            monkeypatch.setattr(occupancy, "mark_free_rays", lambda occ, c, p, t: occ.mark_free_rays_numpy(c, p, t))
        occ = OccupancyMap(OccupancyConfig(size_m=12.0, stride=2))
        for d, T in frames:
            occ.update(d, cam, T)
        maps.append(occ)
    fast, ref = maps
    assert ref.explored.sum() > 2000  # the frames saw a room
    assert np.array_equal(fast.explored, ref.explored) and np.array_equal(fast.hits, ref.hits)


def test_occupancy_ray_kernel_rounds_and_clips_as_world_to_cell():
    """Samples exactly half-way between cell centres (rint: half to even) and samples off the map."""
    occ = OccupancyMap(OccupancyConfig(size_m=2.0, cell_m=0.5))
    occ.origin, occ.floor_z = np.zeros(2), 0.0
    ref = OccupancyMap(OccupancyConfig(size_m=2.0, cell_m=0.5))
    ref.origin, ref.floor_z = np.zeros(2), 0.0
    cam = np.array([0.25, 0.25, 1.0])
    pts = np.array([[0.75, 1.25, 1.0], [-3.0, 0.25, 1.0], [1.25, -0.25, 1.0], [9.0, 9.0, 3.0]])
    t = np.linspace(0.0, 1.0, 8, endpoint=False)[1:]
    from iglnav_geo.navigate.occupancy import mark_free_rays

    mark_free_rays(occ, cam, pts, t)
    ref.mark_free_rays_numpy(cam, pts, t)
    assert ref.explored.any() and np.array_equal(occ.explored, ref.explored)


def test_crop_box_is_the_box_of_the_explored_cells():
    rng = np.random.default_rng(0)
    occ = OccupancyMap(OccupancyConfig(size_m=5.0))
    assert occ.crop_box(0.5) == (slice(0, occ.n), slice(0, occ.n))
    assert occ.crop_box(0.0, include=np.array([[7, 9]])) == (slice(7, 8), slice(9, 10))
    for _ in range(20):
        occ.explored[:] = False
        occ.explored[tuple(rng.integers(0, occ.n, (2, rng.integers(1, 30))))] = True
        inc = rng.integers(-5, occ.n + 5, (rng.integers(0, 3), 2))
        ii, jj = np.nonzero(occ.explored)
        ii, jj = np.concatenate([ii, inc[:, 0]]), np.concatenate([jj, inc[:, 1]])
        m = int(np.ceil(0.3 / occ.cell))
        want = (slice(max(0, ii.min() - m), min(occ.n, ii.max() + m + 1)),
                slice(max(0, jj.min() - m), min(occ.n, jj.max() + m + 1)))
        assert occ.crop_box(0.3, include=inc) == want


def _random_map(rng, n: int = 120) -> OccupancyMap:
    occ = OccupancyMap(OccupancyConfig(size_m=n * 0.05, min_hits=1))
    occ.origin, occ.floor_z = np.array([-1.0, -2.0]), 0.0
    occ.explored[10:-10, 10:-10] = True
    for _ in range(25):  # wall pieces
        i, j = rng.integers(10, n - 10, 2)
        if rng.random() < 0.5:
            occ.hits[i, j:j + rng.integers(3, 25)] = 3
        else:
            occ.hits[i:i + rng.integers(3, 25), j] = 3
    return occ


def _slow_lookahead(field_, xy, lookahead_m):
    """The look-ahead on the whole path, one line-of-sight test per point (the reference)."""
    path = field_.grid_path(xy)
    if len(path) == 0:
        return None
    grid = field_.grid
    along = np.cumsum(np.linalg.norm(np.diff(np.vstack([xy[None], path]), axis=0), axis=1))
    best = path[0]
    if not grid.is_navigable(xy):
        return best
    for k in range(len(path)):
        if along[k] > lookahead_m and k > 0:
            break
        a, b = np.asarray(xy, np.float64), path[k]
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / (grid.cell / 2))) + 1)
        pts = a + np.linspace(0, 1, n)[:, None] * (b - a)
        if np.all(grid.signed_distance(pts) > 0.0):
            best = path[k]
    return best


def test_lookahead_on_the_cut_path_is_the_reference_waypoint():
    rng = np.random.default_rng(7)
    n_checked = 0
    for trial in range(6):
        occ = _random_map(rng)
        grid = plan_grid(occ, PlannerConfig())
        goal = grid.cell_to_world(np.array(np.unravel_index(rng.choice(np.flatnonzero(grid.navigable)),
                                                            grid.shape), np.float64))
        field_ = grid.geodesic(goal)
        for _ in range(15):
            xy = grid.origin + rng.random(2) * np.array(grid.shape[::-1]) * grid.cell
            for look in (0.3, 1.0, 2.5):
                want, got = _slow_lookahead(field_, xy, look), lookahead_waypoint(field_, xy, look)
                assert (want is None) == (got is None)
                if want is not None:
                    assert np.array_equal(want, got)
                    n_checked += 1
    assert n_checked > 100


def test_lines_of_sight_is_one_line_of_sight_per_point():
    rng = np.random.default_rng(1)
    grid = plan_grid(_random_map(rng), PlannerConfig())
    a = grid.cell_to_world(np.array([30.0, 30.0]))
    bs = grid.origin + rng.random((40, 2)) * np.array(grid.shape[::-1]) * grid.cell
    got = grid.lines_of_sight(a, bs)
    want = [grid.line_of_sight(a, b) for b in bs]
    assert got.tolist() == want and 0 < sum(want) < len(want)


def test_planning_grids_and_fields_are_reused_only_for_the_same_map():
    rng = np.random.default_rng(2)
    occ = _random_map(rng)
    cfg = PlannerConfig()
    g1 = plan_grid(occ, cfg)
    assert plan_grid(occ, cfg, include_xy=np.array([[0.5, 0.5]])) is g1  # inside the window: the same grid
    occ.hits[60, 60] = 5                      # the map changed: a new grid, as made from scratch
    g2 = plan_grid(occ, cfg)
    i, j = g2.world_to_cell(occ.cell_to_world(np.array([60, 60])))
    assert g2 is not g1 and g1.navigable[i, j] != g2.navigable[i, j]
    fresh = OccupancyMap(occ.config)
    fresh.origin, fresh.floor_z = occ.origin.copy(), occ.floor_z
    fresh.hits[:], fresh.explored[:] = occ.hits, occ.explored
    g3 = plan_grid(fresh, cfg)
    for k in ("navigable", "sdf", "labels", "origin"):
        assert np.array_equal(getattr(g2, k), getattr(g3, k))
    goal = g2.cell_to_world(np.array([40.0, 50.0]))
    f = g2.geodesic(goal)
    assert g2.geodesic(goal.copy()) is f
    ref = NavGrid(navigable=g2.navigable.copy(), origin=g2.origin, cell=g2.cell, floor_z=0.0, agent_radius=0.15,
                  agent_height=1.5)
    assert np.array_equal(f.distance, type(f).compute(ref, goal).distance)
    a = FMMPlanner(g2, cfg).next_action(g2.cell_to_world(np.array([80.0, 80.0])), 0.3, goal, math.radians(30))
    b = FMMPlanner(ref, cfg).next_action(g2.cell_to_world(np.array([80.0, 80.0])), 0.3, goal, math.radians(30))
    assert a == b


@pytest.mark.parametrize("unexplored_open", [True, False])
def test_a_cached_planning_grid_equals_a_new_one(unexplored_open):
    """Over a sequence of map changes, every grid plan_grid returns equals the one made without the cache."""
    import iglnav_geo.navigate.planner as planner

    rng = np.random.default_rng(5)
    occ = _random_map(rng)
    cfg = PlannerConfig()
    for step in range(12):
        if step % 3:
            occ.hits[tuple(rng.integers(10, 110, (2, 3)))] = 2
        occ.explored[tuple(rng.integers(0, 120, (2, 4)))] = True
        inc = rng.random((1, 2)) * 4
        got = plan_grid(occ, cfg, include_xy=inc, unexplored_open=unexplored_open)
        cache = occ.__dict__.pop("_plan_grids")
        want = planner.plan_grid(occ, cfg, include_xy=inc, unexplored_open=unexplored_open)
        occ._plan_grids = cache
        assert np.array_equal(got.navigable, want.navigable) and np.array_equal(got.origin, want.origin)
        assert got.shape == want.shape and np.array_equal(got.sdf, want.sdf)


def test_set_threads_sets_the_loaded_libraries_and_the_environment(monkeypatch):
    import cv2
    import numba
    import torch

    from iglnav_geo.pipelines.navigate_eval import THREAD_VARIABLES, set_threads

    before = torch.get_num_threads(), cv2.getNumThreads(), numba.get_num_threads()  # launches numba's pool
    for k in THREAD_VARIABLES:
        monkeypatch.delenv(k, raising=False)
    try:
        set_threads(0)  # 0: nothing is touched
        assert not any(k in os.environ for k in THREAD_VARIABLES)
        set_threads(1)
        assert torch.get_num_threads() == 1 and cv2.getNumThreads() == 1 and numba.get_num_threads() == 1
        assert all(os.environ[k] == "1" for k in THREAD_VARIABLES if k != "NUMBA_NUM_THREADS")
        assert "NUMBA_NUM_THREADS" not in os.environ  # numba is loaded: its own setting, not the environment

        @numba.njit
        def twice(x):
            return 2 * x

        assert twice(3) == 6  # a compile after the pool launched re-reads numba's environment: it must not raise
    finally:
        torch.set_num_threads(before[0])
        cv2.setNumThreads(before[1])
        numba.set_num_threads(before[2])


def test_navigate_refuses_a_negative_thread_count(tmp_path, capsys):
    from iglnav_geo.cli import main

    rc = main(["navigate", str(tmp_path / "e.json"), "--agent", "random", "--out", str(tmp_path / "o"), "--threads",
               "-1"])
    assert rc == 2 and "error: --threads is -1" in capsys.readouterr().err


def test_geodesic_field_when_every_navigable_cell_is_inside_the_goal_seed():
    """A navigable patch smaller than the goal's one-cell seed circle has no front for fast marching: the field is
    the straight-line distance there (skfmm itself raises 'no zero contour')."""
    from iglnav_geo.navigate.grid import GeodesicField, NavGrid

    nav = np.zeros((9, 9), bool)
    nav[4, 4] = nav[4, 5] = True
    grid = NavGrid(navigable=nav, origin=np.zeros(2), cell=0.1, floor_z=0.0, agent_radius=0.1, agent_height=1.5)
    goal = np.array([0.42, 0.4])
    f = GeodesicField.compute(grid, goal)
    assert np.isinf(f.distance[~nav]).all()
    assert f.distance[4, 4] == pytest.approx(0.02) and f.distance[4, 5] == pytest.approx(0.08)


def test_geodesic_field_when_the_goal_seed_touches_no_open_cell_outside_it():
    """A goal whose seed circle covers a navigable patch cut off from the rest of the open floor (a frontier in a
    corner of a real scan's map): no zero contour for skfmm. The patch gets its straight-line distance, the other
    component cannot reach the goal (inf), and the field of the other component's own goal is unaffected."""
    from iglnav_geo.navigate.grid import GeodesicField, NavGrid

    nav = np.zeros((12, 12), bool)
    nav[4, 4] = nav[4, 5] = True       # inside the 0.1 m seed of the goal below
    nav[8:11, 1:11] = True             # a separate room, 4-disconnected from the patch
    grid = NavGrid(navigable=nav, origin=np.zeros(2), cell=0.1, floor_z=0.0, agent_radius=0.1, agent_height=1.5)
    f = GeodesicField.compute(grid, np.array([0.42, 0.4]))
    assert f.distance[4, 4] == pytest.approx(0.02) and f.distance[4, 5] == pytest.approx(0.08)
    assert np.isinf(f.distance[8:11, 1:11]).all() and np.isinf(f.distance[~nav]).all()
    room = GeodesicField.compute(grid, np.array([0.1, 0.9]))
    assert room.distance[9, 1] == pytest.approx(0.0, abs=1e-9) and room.distance[9, 10] == pytest.approx(0.9, abs=0.05)
    assert np.isinf(room.distance[4, 4])

"""Fast Marching planning on the agent's own occupancy map, and the next discrete action.

``plan_grid`` turns the occupancy layers into a :class:`~iglnav_geo.navigate.grid.NavGrid` over a window around
what has been explored: occupied cells grown by ``inflate_m`` are blocked; free and unexplored cells are open
(optimistic: frontier targets lie next to unexplored space). ``FMMPlanner.distance_field`` is scikit-fmm's
geodesic distance from the target (:class:`~iglnav_geo.navigate.grid.GeodesicField`, the same code the episode
generator measures paths with); ``next_action`` follows the steepest-descent path to the farthest point in line of
sight within ``lookahead_m`` (:func:`~iglnav_geo.navigate.grid.lookahead_waypoint`) and turns when the heading
error exceeds half a turn.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.navigate.actions import wrap_angle
from iglnav_geo.navigate.grid import NavGrid, lookahead_waypoint

GRID_CACHE = 4  # planning grids kept per occupancy map (one map state is planned on several times a step)


@dataclass
class PlannerConfig(ConfigBase):
    inflate_m: float = 0.15          # obstacles grown by this (agent radius 0.1 m + a margin)
    lookahead_m: float = 1.0         # waypoint at most this far along the path
    window_margin_m: float = 1.5     # plan on the explored box grown by this
    arrive_m: float = 0.3            # within this geodesic distance the target is reached


def inflate(mask: np.ndarray, radius_cells: float) -> np.ndarray:
    """``mask`` grown by a disc of ``radius_cells`` (Euclidean distance transform)."""
    from scipy import ndimage

    if not mask.any() or radius_cells <= 0:
        return mask.copy()
    return ndimage.distance_transform_edt(~mask) <= radius_cells


def plan_grid(occ, config: PlannerConfig, include_xy: Optional[np.ndarray] = None,
              unexplored_open: bool = True):
    """A :class:`NavGrid` over the window of ``occ`` that holds the explored cells and ``include_xy (K, 2)``."""
    inc = None if include_xy is None else occ.world_to_cell(np.asarray(include_xy, dtype=np.float64).reshape(-1, 2))
    rs, cs = occ.crop_box(config.window_margin_m, include=inc)
    occupied = (occ.hits[rs, cs] >= occ.config.min_hits) | occ.bumped[rs, cs]  # occ.occupied[rs, cs]
    explored = None if unexplored_open else occ.explored[rs, cs]
    origin = occ.cell_to_world(np.array([rs.start, cs.start], dtype=np.float64))
    key = _grid_key(occupied, explored, origin, occ, config)
    cache = occ.__dict__.setdefault("_plan_grids", {})
    grid = cache.pop(key, None)
    if grid is None:  # the same layers in the same window give the same grid: the last few are kept
        blocked = inflate(occupied, config.inflate_m / occ.cell)
        open_ = ~blocked if unexplored_open else (explored & ~blocked)
        grid = NavGrid(navigable=open_, origin=origin, cell=occ.cell, floor_z=occ.floor_z or 0.0,
                       agent_radius=config.inflate_m, agent_height=occ.config.agent_height_m)
        if len(cache) >= GRID_CACHE:
            cache.pop(next(iter(cache)))
    cache[key] = grid
    return grid


def _grid_key(occupied: np.ndarray, explored: Optional[np.ndarray], origin: np.ndarray, occ, config) -> tuple:
    """What a planning grid is made of: the window's occupied (and, where unexplored cells are closed, explored)
    cells, where the window lies, and the settings that shape it."""
    import hashlib

    h = hashlib.blake2b(np.packbits(occupied).tobytes(), digest_size=16)
    if explored is not None:
        h.update(np.packbits(explored).tobytes())
    return (occupied.shape, origin.tobytes(), h.hexdigest(), explored is None, float(occ.cell), float(config.inflate_m),
            float(occ.floor_z or 0.0), float(occ.config.agent_height_m))


def snap_to_open(grid, xy: np.ndarray, max_m: float = 1.0) -> Optional[np.ndarray]:
    """The open cell centre nearest to ``xy`` within ``max_m`` (the target itself when open); None if none."""
    xy = np.asarray(xy, dtype=np.float64)[:2]
    if grid.is_navigable(xy):
        return xy
    ij = grid.world_to_cell(xy)
    r = int(np.ceil(max_m / grid.cell))
    ny, nx = grid.shape
    i0, i1 = max(0, ij[0] - r), min(ny, ij[0] + r + 1)
    j0, j1 = max(0, ij[1] - r), min(nx, ij[1] + r + 1)
    if i0 >= i1 or j0 >= j1:
        return None
    sub = grid.navigable[i0:i1, j0:j1]
    if not sub.any():
        return None
    ii, jj = np.nonzero(sub)
    d = (ii + i0 - ij[0]) ** 2 + (jj + j0 - ij[1]) ** 2
    k = int(np.argmin(d))
    if d[k] > r * r:
        return None
    return grid.cell_to_world(np.array([ii[k] + i0, jj[k] + j0], dtype=np.float64))


class FMMPlanner:
    """Distance fields and actions on one planning grid."""

    def __init__(self, grid, config: Optional[PlannerConfig] = None):
        self.grid = grid
        self.config = config or PlannerConfig()

    def distance_field(self, target_xy: np.ndarray):
        return self.grid.geodesic(np.asarray(target_xy, dtype=np.float64)[:2])

    def waypoint(self, field_, xy: np.ndarray) -> Optional[np.ndarray]:
        return lookahead_waypoint(field_, xy, self.config.lookahead_m)

    def next_action(self, xy: np.ndarray, yaw: float, target_xy: np.ndarray, turn_angle: float,
                    field_=None, arrive_m: Optional[float] = None) -> tuple[str, dict]:
        """``(action, info)`` towards ``target_xy``: "arrived" when within ``arrive_m`` (geodesic; None: the
        config's), "unreachable" when the target cannot be reached on this grid, else one of move_forward /
        turn_left / turn_right."""
        xy = np.asarray(xy, dtype=np.float64)[:2]
        if field_ is None:
            try:
                field_ = self.distance_field(target_xy)
            except ValueError:  # scikit-fmm: the target cell gives no zero level set (off the open grid)
                return "unreachable", {"distance_m": math.inf}
        f = field_
        start = xy
        d = float(f.at(xy))
        if not self.grid.is_navigable(xy):
            # the agent's own cell may be blocked by inflation next to a wall: plan from the nearest open cell
            start = snap_to_open(self.grid, xy, 0.4)
            d = float(f.at(start)) if start is not None else math.inf
        if not np.isfinite(d):
            return "unreachable", {"distance_m": d}
        if d <= (self.config.arrive_m if arrive_m is None else arrive_m):
            return "arrived", {"distance_m": d}
        wp = self.waypoint(f, start)
        if wp is None:
            return "unreachable", {"distance_m": d}
        v = wp - xy
        if np.linalg.norm(v) < 1e-6:
            return "move_forward", {"distance_m": d, "waypoint": wp.tolist()}
        err = wrap_angle(math.atan2(v[1], v[0]) - yaw)
        if abs(err) > turn_angle / 2 + 1e-6:
            return ("turn_left" if err > 0 else "turn_right"), {"distance_m": d, "waypoint": wp.tolist()}
        return "move_forward", {"distance_m": d, "waypoint": wp.tolist()}

"""Bird's-eye occupancy from posed depth: every cell is unexplored, free or occupied.

Per frame (``OccupancyMap.update``): the depth image is subsampled every ``stride`` pixels and back-projected into
the world (z-up) with the frame's pose. A point between ``obstacle_min_m`` and ``agent_height_m`` above the floor
marks its cell occupied (hits are counted; ``min_hits`` make a cell occupied, so single noisy pixels do not block
a doorway); a point on the floor (below ``obstacle_min_m``) marks its cell explored. The ray from the camera to
every valid point within ``max_range_m`` marks the cells it crosses explored (free space the sensor looked
through), for the part of the ray below the agent's height. Occupied always wins over explored-free.

The grid is fixed-size, centred on the first pose (``size_m`` square), world-aligned: cell ``(i, j)`` (row i
along +y, column j along +x) has its centre at ``origin + (j, i) * cell``, the layout of
:class:`iglnav_geo.navigate.grid.NavGrid`, so the planner reuses the simulator's geodesic tools.
The floor is ``camera z - camera_height_m`` (the robot knows where its own camera is mounted; nothing else).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from iglnav_geo.config import ConfigBase, validate_config
from iglnav_geo.errors import ConfigError

UNEXPLORED, FREE, OCCUPIED = 0, 1, 2


@dataclass
class OccupancyConfig(ConfigBase):
    cell_m: float = 0.05
    size_m: float = 40.0            # square map, centred on the first pose
    stride: int = 4                 # depth pixel subsampling
    max_range_m: float = 5.0        # depth beyond this is ignored (noisy far returns)
    obstacle_min_m: float = 0.12    # above the floor: an obstacle (the simulator's max climb is 0.2 m)
    agent_height_m: float = 1.5     # points above this do not block the agent
    camera_height_m: float = 1.25   # camera above the floor
    min_hits: int = 2               # depth hits before a cell counts as occupied
    ray_samples: int = 24           # free-space samples per ray

    def validate(self) -> "OccupancyConfig":
        for name, ok in (("cell_m", self.cell_m > 0), ("size_m", self.size_m > 2 * self.cell_m),
                         ("stride", self.stride >= 1), ("max_range_m", self.max_range_m > 0),
                         ("min_hits", self.min_hits >= 1), ("ray_samples", self.ray_samples >= 2)):
            if not ok:
                raise ConfigError(f"occupancy option {name} is {getattr(self, name)!r}", name,
                                  "a positive value")
        return self


class OccupancyMap:
    """The agent's own BEV map (see the module docstring)."""

    def __init__(self, config: Optional[OccupancyConfig] = None):
        self.config = validate_config(config or OccupancyConfig(), "occupancy")
        n = int(round(self.config.size_m / self.config.cell_m))
        self.n = n
        self.hits = np.zeros((n, n), dtype=np.int32)
        self.explored = np.zeros((n, n), dtype=bool)
        self.origin: Optional[np.ndarray] = None  # (2,) world XY of the centre of cell (0, 0)
        self.floor_z: Optional[float] = None
        self.bumped = np.zeros((n, n), dtype=bool)  # cells marked blocked by collisions (recovery)
        self.frames = 0

    @property
    def cell(self) -> float:
        return self.config.cell_m

    @property
    def shape(self) -> tuple[int, int]:
        return self.hits.shape

    # ------------------------------------------------------------------ coordinates
    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """``(..., 2)`` world XY -> ``(..., 2)`` integer (row, col), unclipped."""
        f = (np.asarray(xy, dtype=np.float64)[..., :2] - self.origin) / self.cell
        return np.stack([np.rint(f[..., 1]), np.rint(f[..., 0])], axis=-1).astype(np.int64)

    def cell_to_world(self, ij: np.ndarray) -> np.ndarray:
        ij = np.asarray(ij, dtype=np.float64)
        return np.stack([self.origin[0] + ij[..., 1] * self.cell, self.origin[1] + ij[..., 0] * self.cell], axis=-1)

    def inside(self, ij: np.ndarray) -> np.ndarray:
        ij = np.asarray(ij)
        return (ij[..., 0] >= 0) & (ij[..., 0] < self.n) & (ij[..., 1] >= 0) & (ij[..., 1] < self.n)

    # ------------------------------------------------------------------ layers
    @property
    def occupied(self) -> np.ndarray:
        return (self.hits >= self.config.min_hits) | self.bumped

    @property
    def free(self) -> np.ndarray:
        return self.explored & ~self.occupied

    def state(self) -> np.ndarray:
        """``(n, n)`` uint8: UNEXPLORED 0, FREE 1, OCCUPIED 2."""
        s = np.where(self.explored, FREE, UNEXPLORED).astype(np.uint8)
        s[self.occupied] = OCCUPIED
        return s

    # ------------------------------------------------------------------ update
    def _start(self, T_world_cam: np.ndarray) -> None:
        c = self.config
        p = np.asarray(T_world_cam, dtype=np.float64)[:3, 3]
        half = (self.n - 1) / 2.0
        self.origin = p[:2] - half * c.cell_m
        self.floor_z = float(p[2] - c.camera_height_m)

    def mark(self, cells: np.ndarray, layer: str = "explored") -> None:
        """Set ``cells (N, 2)`` (row, col) in ``layer`` ('explored' or 'bumped'), ignoring those outside."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        cells = cells[self.inside(cells)]
        getattr(self, layer)[cells[:, 0], cells[:, 1]] = True

    def update(self, depth: np.ndarray, camera, T_world_cam: np.ndarray) -> dict:
        """Integrate one depth image (float32 metres, 0 invalid) taken by ``camera`` at ``T_world_cam``."""
        c = self.config
        T = np.asarray(T_world_cam, dtype=np.float64)
        if self.origin is None:
            self._start(T)
        d = np.asarray(depth, dtype=np.float32)[::c.stride, ::c.stride]
        vv, uu = np.mgrid[0:depth.shape[0]:c.stride, 0:depth.shape[1]:c.stride]
        ok = (d > 0) & (d <= c.max_range_m) & np.isfinite(d)
        z = d[ok].astype(np.float64)
        x = (uu[ok] - camera.cx) / camera.fx * z
        y = (vv[ok] - camera.cy) / camera.fy * z
        pts = np.stack([x, y, z], axis=1) @ T[:3, :3].T + T[:3, 3]
        h = pts[:, 2] - self.floor_z
        cam = T[:3, 3]
        # free space along the rays (the part below the agent's height), then the end points
        t = np.linspace(0.0, 1.0, c.ray_samples, endpoint=False)[1:]
        mark_free_rays(self, cam, pts, t)
        ij = self.world_to_cell(pts[:, :2])
        inside = self.inside(ij)
        obst = inside & (h >= c.obstacle_min_m) & (h <= c.agent_height_m)
        np.add.at(self.hits, (ij[obst, 0], ij[obst, 1]), 1)
        floor = inside & (h < c.obstacle_min_m)
        self.explored[ij[floor, 0], ij[floor, 1]] = True
        self.explored[ij[obst, 0], ij[obst, 1]] = True
        self.mark(self.world_to_cell(cam[None, :2]))  # the agent stands on free floor
        self._fill_holes(ij[inside])
        self.frames += 1
        return {"points": int(len(pts)), "obstacle_points": int(obst.sum()), "floor_points": int(floor.sum())}

    def mark_free_rays_numpy(self, cam: np.ndarray, pts: np.ndarray, t: np.ndarray) -> None:
        """The reference of :func:`mark_free_rays`: every ray sample as one numpy array."""
        ray = cam[None, None, :] + t[None, :, None] * (pts - cam)[:, None, :]
        below = (ray[..., 2] - self.floor_z) < self.config.agent_height_m
        self.mark(self.world_to_cell(ray[below][:, :2]))

    def _fill_holes(self, cells: np.ndarray) -> None:
        """Unexplored cells whose four neighbours are explored become explored: far rays sample free space
        more sparsely than the grid, and such pinholes would read as frontiers. Only inside the frame's box."""
        if len(cells) == 0:
            return
        i0, j0 = np.maximum(cells.min(axis=0) - 1, 0)
        i1, j1 = np.minimum(cells.max(axis=0) + 2, self.n)
        for lo, hi in ((i0, i1), (j0, j1)):
            if hi - lo < 3:
                return
        e = self.explored[i0:i1, j0:j1]
        inner = e[1:-1, 1:-1]
        hole = ~inner & e[:-2, 1:-1] & e[2:, 1:-1] & e[1:-1, :-2] & e[1:-1, 2:]
        inner |= hole

    def crop_box(self, margin_m: float = 1.0, include: Optional[np.ndarray] = None) -> tuple[slice, slice]:
        """Row/column slices of the explored bounding box grown by ``margin_m`` (and holding the cells
        ``include (K, 2)``): planning runs on this window, not on the whole map."""
        rows, cols = np.flatnonzero(self.explored.any(1)), np.flatnonzero(self.explored.any(0))
        ii, jj = rows[[0, -1]] if len(rows) else rows, cols[[0, -1]] if len(cols) else cols  # the extremes
        if include is not None and len(include):
            inc = np.asarray(include).reshape(-1, 2)
            ii, jj = np.concatenate([ii, inc[:, 0]]), np.concatenate([jj, inc[:, 1]])
        m = int(np.ceil(margin_m / self.cell))
        if len(ii) == 0:
            return slice(0, self.n), slice(0, self.n)
        return (slice(max(0, ii.min() - m), min(self.n, ii.max() + m + 1)),
                slice(max(0, jj.min() - m), min(self.n, jj.max() + m + 1)))


def mark_free_rays(occ: OccupancyMap, cam: np.ndarray, pts: np.ndarray, t: np.ndarray) -> None:
    """Mark explored the cells that the rays from ``cam (3,)`` to ``pts (N, 3)`` cross at the fractions ``t``
    below the agent's height (:func:`~iglnav_geo.navigate.occupancy_kernels.mark_rays`; the numpy reference
    :meth:`OccupancyMap.mark_free_rays_numpy` without numba)."""
    try:
        from iglnav_geo.navigate.occupancy_kernels import mark_rays
    except ImportError:  # numba missing: the numpy reference
        occ.mark_free_rays_numpy(cam, pts, t)
        return
    mark_rays(np.ascontiguousarray(cam, np.float64), np.ascontiguousarray(pts, np.float64),
              np.ascontiguousarray(t, np.float64), float(occ.floor_z), float(occ.config.agent_height_m),
              np.ascontiguousarray(occ.origin, np.float64), float(occ.cell), occ.explored)

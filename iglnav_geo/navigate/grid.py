"""The 2D navigable grid and geodesic distance (scikit-fmm): the type the simulator builds from a scene
(:func:`iglnav_geo.sim.navigable.build_navgrid`) and the agent's planner builds from its own occupancy map
(:func:`iglnav_geo.navigate.planner.plan_grid`), and the one look-ahead waypoint routine both follow.

Positions are continuous; a point is navigable when the bilinear signed distance field of the grid is positive, so
the boundary runs half-way between a navigable and a blocked cell centre. Grid arrays are ``(ny, nx)``: row = y.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from iglnav_geo.errors import SceneError

FIELD_CACHE = 8  # geodesic fields kept per grid (the agent's targets of one map state: frontier, goal, endgame)


@dataclass
class NavGrid:
    """The navigable grid: ``navigable (ny, nx)`` bool, cell centres at ``origin + (j, i) * cell`` (x = col j)."""

    navigable: np.ndarray
    origin: np.ndarray  # (2,) world XY of the centre of cell (0, 0)
    cell: float
    floor_z: float
    agent_radius: float
    agent_height: float
    floor: Optional[np.ndarray] = None  # (ny, nx) floor cells (before obstacles / radius)
    obstacles: Optional[np.ndarray] = None  # (ny, nx) obstacle cells (slices and headroom)
    sdf: np.ndarray = field(default=None, repr=False)
    labels: np.ndarray = field(default=None, repr=False)

    def __post_init__(self) -> None:
        from scipy import ndimage

        nav = self.navigable.astype(bool)
        self.navigable = nav
        inside = ndimage.distance_transform_edt(nav)
        outside = ndimage.distance_transform_edt(~nav)
        self.sdf = (np.where(nav, inside, -outside) * self.cell).astype(np.float64)
        self.labels, self.n_components = ndimage.label(nav)  # 4-connectivity

    # ------------------------------------------------------------------ coordinates
    @property
    def shape(self) -> tuple[int, int]:
        return self.navigable.shape

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """``(..., 2)`` world XY -> ``(..., 2)`` integer (row i, col j) of the nearest cell centre (unclipped)."""
        xy = np.asarray(xy, dtype=np.float64)[..., :2]
        f = (xy - self.origin) / self.cell
        return np.stack([np.rint(f[..., 1]), np.rint(f[..., 0])], axis=-1).astype(np.int64)

    def cell_to_world(self, ij: np.ndarray) -> np.ndarray:
        ij = np.asarray(ij, dtype=np.float64)
        return np.stack([self.origin[0] + ij[..., 1] * self.cell, self.origin[1] + ij[..., 0] * self.cell], axis=-1)

    def bilinear_corners(self, field_: np.ndarray, xy: np.ndarray, fill: float):
        """The four grid corners around continuous ``xy (..., 2)``: yields ``(weight, value)`` per corner, with
        ``fill`` for corners outside the grid."""
        xy = np.asarray(xy, dtype=np.float64)[..., :2]
        f = (xy - self.origin) / self.cell
        j0 = np.floor(f[..., 0]).astype(np.int64)
        i0 = np.floor(f[..., 1]).astype(np.int64)
        fx = f[..., 0] - j0
        fy = f[..., 1] - i0
        ny, nx = field_.shape
        for di, dj, w in ((0, 0, (1 - fx) * (1 - fy)), (0, 1, fx * (1 - fy)), (1, 0, (1 - fx) * fy), (1, 1, fx * fy)):
            i = i0 + di
            j = j0 + dj
            ok = (i >= 0) & (i < ny) & (j >= 0) & (j < nx)
            yield w, np.where(ok, field_[np.clip(i, 0, ny - 1), np.clip(j, 0, nx - 1)], fill)

    def _bilinear(self, field_: np.ndarray, xy: np.ndarray, fill: float) -> np.ndarray:
        return sum(w * v for w, v in self.bilinear_corners(field_, xy, fill))

    def signed_distance(self, xy: np.ndarray) -> np.ndarray:
        """Metres from the navigable boundary (positive inside), bilinear."""
        return self._bilinear(self.sdf, xy, fill=-self.cell)

    def is_navigable(self, xy: np.ndarray) -> np.ndarray:
        return self.signed_distance(xy) > 0.0

    def component_of(self, xy: np.ndarray) -> int:
        """Label (>= 1) of the navigable component holding ``xy`` (0 when not on navigable space)."""
        i, j = self.world_to_cell(xy)
        if not (0 <= i < self.shape[0] and 0 <= j < self.shape[1]):
            return 0
        return int(self.labels[i, j])

    def largest_component(self) -> int:
        if self.n_components == 0:
            return 0
        counts = np.bincount(self.labels.ravel())[1:]
        return int(np.argmax(counts)) + 1

    def sample_navigable(self, rng: np.random.Generator, component: Optional[int] = None,
                         min_clearance: float = 0.0) -> np.ndarray:
        """A random navigable cell centre ``(2,)`` (in ``component`` when given, at least ``min_clearance`` from
        the boundary)."""
        mask = self.navigable if component is None else (self.labels == component)
        if min_clearance > 0:
            mask = mask & (self.sdf >= min_clearance)
        idx = np.flatnonzero(mask)
        if len(idx) == 0:
            raise SceneError("scene has no navigable floor", "navigable grid",
                             f"free floor for an agent of radius {self.agent_radius} m, height {self.agent_height} m")
        k = idx[rng.integers(len(idx))]
        return self.cell_to_world(np.array(np.unravel_index(k, self.shape)))

    def line_of_sight(self, a: np.ndarray, b: np.ndarray, clearance: float = 0.0) -> bool:
        """True when the straight segment a-b stays on navigable space (sampled every cell / 2)."""
        return bool(self.lines_of_sight(a, np.asarray(b, dtype=np.float64)[None, :2], clearance)[0])

    def lines_of_sight(self, a: np.ndarray, bs: np.ndarray, clearance: float = 0.0) -> np.ndarray:
        """:meth:`line_of_sight` from ``a`` to each point of ``bs (K, 2)``: ``(K,)`` bool (one field lookup for
        every segment's samples)."""
        a = np.asarray(a, dtype=np.float64)[:2]
        pts = []
        for b in np.asarray(bs, dtype=np.float64).reshape(-1, 2):
            n = max(2, int(np.ceil(np.linalg.norm(b - a) / (self.cell / 2))) + 1)
            pts.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
        if not pts:
            return np.zeros(0, bool)
        ok = self.signed_distance(np.concatenate(pts)) > clearance
        ends = np.cumsum([len(p) for p in pts])
        return np.logical_and.reduceat(ok, ends - np.array([len(p) for p in pts]))

    def geodesic(self, goal_xy: np.ndarray) -> "GeodesicField":
        """The geodesic field to ``goal_xy``; the last few fields of this grid are kept (a grid is not changed
        once made, so the same goal gives the same field: the caller shares it, read-only)."""
        goal = np.asarray(goal_xy, dtype=np.float64)[:2]
        cache = self.__dict__.setdefault("_fields", {})
        key = goal.tobytes()
        hit = cache.pop(key, None)
        if hit is None:
            hit = GeodesicField.compute(self, goal)
            if len(cache) >= FIELD_CACHE:
                cache.pop(next(iter(cache)))
        cache[key] = hit
        return hit

    def to_dict(self) -> dict:
        return {"cell_m": self.cell, "shape": list(self.shape), "origin": self.origin.tolist(),
                "floor_z": self.floor_z, "agent_radius_m": self.agent_radius, "agent_height_m": self.agent_height,
                "navigable_area_m2": float(self.navigable.sum() * self.cell**2), "components": int(self.n_components)}


def _has_front(phi: np.ndarray, mask: np.ndarray) -> bool:
    """Whether scikit-fmm finds a zero contour in ``phi`` outside ``mask``: an open cell at zero, or two 4-adjacent
    open cells of opposite sign. Without one, nothing outside the goal's seed is connected to it (skfmm raises)."""
    open_ = ~mask
    if np.any((phi == 0) & open_):
        return True
    neg = (phi < 0) & open_
    pos = (phi > 0) & open_
    rows = (neg[1:, :] & pos[:-1, :]) | (pos[1:, :] & neg[:-1, :])
    cols = (neg[:, 1:] & pos[:, :-1]) | (pos[:, 1:] & neg[:, :-1])
    return bool(rows.any() or cols.any())


@dataclass
class GeodesicField:
    """Geodesic distance (metres) from every navigable cell to a goal point, by Fast Marching (scikit-fmm).

    The goal is seeded as a circle of radius one cell whose signed distance is exact, so the field is
    sub-cell accurate near the goal; unreachable cells are ``inf``.
    """

    grid: NavGrid
    goal: np.ndarray  # (2,)
    distance: np.ndarray  # (ny, nx)

    @classmethod
    def compute(cls, grid: NavGrid, goal_xy: np.ndarray) -> "GeodesicField":
        import skfmm

        goal = np.asarray(goal_xy, dtype=np.float64)[:2]
        ny, nx = grid.shape
        jj, ii = np.meshgrid(np.arange(nx), np.arange(ny))
        cx = grid.origin[0] + jj * grid.cell
        cy = grid.origin[1] + ii * grid.cell
        eu = np.hypot(cx - goal[0], cy - goal[1])
        r0 = grid.cell
        phi = eu - r0
        mask = ~grid.navigable
        inside = (phi < 0) & ~mask
        if not np.any(inside):  # goal off the navigable grid: nothing can reach it
            return cls(grid, goal, np.full((ny, nx), np.inf))
        if not _has_front(phi, mask):  # the seed's navigable cells touch no navigable cell outside it
            return cls(grid, goal, np.where(inside, eu, np.inf))
        d = skfmm.distance(np.ma.MaskedArray(phi, mask), dx=grid.cell)
        dd = np.ma.filled(d.astype(np.float64), np.inf)
        geo = np.where(phi < 0, eu, dd + r0)
        geo[mask] = np.inf
        return cls(grid, goal, geo)

    def at(self, xy: np.ndarray) -> np.ndarray:
        """Geodesic distance at continuous ``xy (..., 2)``: bilinear over the finite neighbours (inf if none)."""
        xy = np.asarray(xy, dtype=np.float64)[..., :2]
        num = np.zeros(xy.shape[:-1])
        den = np.zeros(xy.shape[:-1])
        for w, v in self.grid.bilinear_corners(self.distance, xy, np.inf):
            fin = np.isfinite(v)
            num = num + w * np.where(fin, v, 0.0)
            den = den + np.where(fin, w, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(den > 1e-9, num / np.maximum(den, 1e-12), np.inf)
        # a point right next to the goal: the field's own error is below the exact distance
        eu = np.linalg.norm(xy - self.goal, axis=-1)
        return np.where(np.isfinite(out), np.maximum(out, eu), out)

    def reachable(self, xy: np.ndarray) -> bool:
        return bool(np.isfinite(self.at(xy)))

    def grid_path(self, start_xy: np.ndarray, max_cells: int = 100000, until_m: Optional[float] = None) -> np.ndarray:
        """Steepest-descent cell path (8-neighbours) from ``start_xy`` to the goal: ``(P, 2)`` world XY, the goal
        last. Empty when the start is unreachable. ``until_m``: only the beginning, up to the first two cells
        more than ``until_m`` along the path from ``start_xy`` (the goal is then left off unless reached)."""
        g = self.grid
        D = self.distance
        ij = g.world_to_cell(start_xy)
        ny, nx = g.shape
        i, j = int(np.clip(ij[0], 0, ny - 1)), int(np.clip(ij[1], 0, nx - 1))
        if not np.isfinite(D[i, j]):
            # start on a blocked cell next to free space: step to the best finite neighbour
            best = None
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    a, b = i + di, j + dj
                    if 0 <= a < ny and 0 <= b < nx and np.isfinite(D[a, b]) and (best is None or D[a, b] < best[0]):
                        best = (D[a, b], a, b)
            if best is None:
                return np.zeros((0, 2))
            i, j = best[1], best[2]
        path, reached = _descend(D, i, j, g.cell * 1.5, max_cells, until_m, g, start_xy)
        pts = g.cell_to_world(np.array(path, dtype=np.float64))
        return np.concatenate([pts, self.goal[None]], axis=0) if reached else pts


def _descend(D: np.ndarray, i: int, j: int, stop: float, max_cells: int, until_m: Optional[float], g,
             start_xy) -> tuple[list, bool]:
    """The steepest-descent cells from ``(i, j)`` on ``D`` until ``D <= stop``, a local minimum or ``max_cells``
    (``reached``: True), or, with ``until_m``, past the second cell more than ``until_m`` (plus a cell, so that
    rounding cannot cut it short) along the path from ``start_xy`` (``reached``: False)."""
    ny, nx = D.shape
    path = [(i, j)]
    offs = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]
    if until_m is not None:
        limit, beyond = until_m + g.cell, 0
        x0, y0 = float(g.origin[0]), float(g.origin[1])
        px, py = float(start_xy[0]), float(start_xy[1])
        along = 0.0
    for _ in range(max_cells):
        if until_m is not None:
            cx, cy = x0 + j * g.cell, y0 + i * g.cell
            along += ((cx - px) ** 2 + (cy - py) ** 2) ** 0.5
            px, py = cx, cy
            beyond += along > limit
            if beyond >= 2:
                return path, False
        cur = D[i, j]
        if cur <= stop:
            break
        best = (cur, i, j)
        for di, dj in offs:
            a, b = i + di, j + dj
            if 0 <= a < ny and 0 <= b < nx:
                v = D[a, b]
                if v < best[0]:
                    best = (v, a, b)
        if best[1] == i and best[2] == j:
            break
        i, j = best[1], best[2]
        path.append((i, j))
    return path, True


def lookahead_waypoint(field_: "GeodesicField", xy: np.ndarray, lookahead_m: float) -> Optional[np.ndarray]:
    """The farthest point of the steepest-descent path from ``xy`` (within ``lookahead_m`` along it) that is in
    straight line of sight on the field's grid; the path's first cell when none is (``xy`` itself off the open
    grid); None when ``xy`` cannot reach the field's goal."""
    path = field_.grid_path(xy, until_m=lookahead_m)  # the path beyond the look-ahead is not looked at
    if len(path) == 0:
        return None
    grid = field_.grid
    seg = np.linalg.norm(np.diff(np.vstack([xy[None], path]), axis=0), axis=1)
    along = np.cumsum(seg)
    best = path[0]
    if not grid.is_navigable(xy):
        return best  # no line of sight leaves a blocked start (clearance 0: the same test)
    past = np.flatnonzero((along > lookahead_m) & (np.arange(len(path)) > 0))
    n = int(past[0]) if len(past) else len(path)
    seen = np.flatnonzero(grid.lines_of_sight(xy, path[:n], clearance=0.0))
    return path[seen[-1]] if len(seen) else best

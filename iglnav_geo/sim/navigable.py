"""Navigable floor of a scene: its :class:`~iglnav_geo.navigate.grid.NavGrid` (the grid type and geodesic
distance live in :mod:`iglnav_geo.navigate.grid`, which the planner uses too).

How a cell (``cell`` metres square, centres on a regular XY grid) becomes navigable for an agent of radius ``r``
and height ``h`` (a vertical cylinder standing on the floor):

1. *floor*: a ray cast down from ``floor_z + max_climb`` hits a surface at most ``max_climb`` above (or 0.1 m
   below) the floor height. The floor height is the z with the most up-facing area in the lower half of the scene
   (``floor_z`` overrides).
2. *headroom*: a ray cast up from the floor hit (plus ``max_climb``) meets nothing below ``h`` (tables, beds,
   the inside of closed furniture are not navigable).
3. *obstacles*: the mesh is sliced by horizontal planes every 0.1 m between ``max_climb`` and ``h`` above the
   floor; each slice's segments are drawn into the grid (walls are thin: this catches them from either side).
4. navigable = floor and headroom, and farther than ``r`` from every obstacle, non-floor or low-headroom cell
   (exact Euclidean distance transform: the agent's body fits).

Positions are continuous; a point is navigable when the bilinear signed distance field of the grid is positive, so
the boundary runs half-way between a navigable and a blocked cell centre. Grid arrays are ``(ny, nx)``: row = y.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from iglnav_geo.errors import Hint, SceneError
from iglnav_geo.navigate.grid import GeodesicField, NavGrid  # noqa: F401  (the grid type lives below the simulator)

MISS = 4294967295


def estimate_floor_z(scene) -> float:
    """The height with the most up-facing (|n_z| > 0.9) surface area in the lower half of the scene (5 cm bins)."""
    if "floor_z" in scene.meta:
        return float(scene.meta["floor_z"])
    n = scene.face_normals
    a = scene.face_areas
    zc = scene.vertices[scene.triangles].mean(axis=1)[:, 2]
    lo, hi = scene.bounds
    sel = (np.abs(n[:, 2]) > 0.9) & (zc <= lo[2] + 0.5 * (hi[2] - lo[2]))
    if not np.any(sel):
        raise SceneError("scene has no navigable floor (no horizontal surface in its lower half)", scene.name,
                         "a mesh with a floor", hint=Hint("up_axis"))
    bins = np.arange(lo[2] - 0.025, lo[2] + 0.5 * (hi[2] - lo[2]) + 0.05, 0.05)
    hist, edges = np.histogram(zc[sel], bins=bins, weights=a[sel])
    k = int(np.argmax(hist))
    inb = sel & (zc >= edges[k]) & (zc < edges[k + 1])
    return float(np.average(zc[inb], weights=a[inb] + 1e-12))


def _slice_segments(V: np.ndarray, F: np.ndarray, z: float) -> np.ndarray:
    """Segments ``(S, 2, 2)`` (XY) where the plane at height ``z`` cuts the triangles."""
    tz = V[F][:, :, 2]  # (M, 3)
    T = V[F]
    sel = (tz.min(axis=1) < z) & (tz.max(axis=1) > z)
    if not np.any(sel):
        return np.zeros((0, 2, 2))
    T = T[sel]
    tz = tz[sel]
    pts = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        za, zb = tz[:, a], tz[:, b]
        cross = (za - z) * (zb - z) < 0
        s = np.where(cross, (z - za) / np.where(cross, zb - za, 1.0), np.nan)
        p = T[:, a, :2] + s[:, None] * (T[:, b, :2] - T[:, a, :2])
        pts.append(p)
    P = np.stack(pts, axis=1)  # (m, 3, 2) with NaN for edges that do not cross
    ok = ~np.isnan(P[..., 0])
    seg = np.zeros((len(P), 2, 2))
    cnt = np.zeros(len(P), dtype=int)
    for e in range(3):
        for i in np.flatnonzero(ok[:, e] & (cnt < 2)):
            seg[i, cnt[i]] = P[i, e]
            cnt[i] += 1
    return seg[cnt == 2]


def _segment_points(seg: np.ndarray, step: float) -> np.ndarray:
    """Points every ``step`` along segments ``(S, 2, 2)`` -> ``(P, 2)`` (endpoints included)."""
    if len(seg) == 0:
        return np.zeros((0, 2))
    L = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    n = np.maximum(1, np.ceil(L / step).astype(int))
    idx = np.repeat(np.arange(len(seg)), n + 1)
    t = np.concatenate([np.linspace(0, 1, k + 1) for k in n])
    return seg[idx, 0] + t[:, None] * (seg[idx, 1] - seg[idx, 0])


def build_navgrid(scene, agent_radius: float, agent_height: float, cell: float = 0.05, max_climb: float = 0.2,
                  floor_z: Optional[float] = None) -> NavGrid:
    """The :class:`NavGrid` of ``scene`` for a cylinder agent (see the module docstring). Cached on the scene."""
    key = (round(agent_radius, 4), round(agent_height, 4), round(cell, 4), round(max_climb, 4), floor_z)
    cache = getattr(scene, "_navgrids", None)
    if cache is None:
        cache = {}
        scene._navgrids = cache
    if key in cache:
        return cache[key]
    import open3d as o3d
    from scipy import ndimage

    fz = estimate_floor_z(scene) if floor_z is None else float(floor_z)
    lo, hi = scene.bounds
    x0, y0 = lo[0] - cell, lo[1] - cell
    nx = int(np.ceil((hi[0] + cell - x0) / cell)) + 1
    ny = int(np.ceil((hi[1] + cell - y0) / cell)) + 1
    if nx * ny > 4e7:
        raise SceneError(f"scene footprint is {hi[0] - lo[0]:.0f} x {hi[1] - lo[1]:.0f} m", scene.name,
                         "a building-sized mesh in metres (check the units)")
    jj, ii = np.meshgrid(np.arange(nx), np.arange(ny))
    X = x0 + jj * cell
    Y = y0 + ii * cell
    N = nx * ny
    rc = scene.raycaster
    # 1. floor: down from floor + max_climb
    rays = np.zeros((N, 6), dtype=np.float32)
    rays[:, 0] = X.ravel()
    rays[:, 1] = Y.ravel()
    rays[:, 2] = fz + max_climb
    rays[:, 5] = -1.0
    hit = rc.cast_rays(o3d.core.Tensor.from_numpy(rays))
    t = hit["t_hit"].numpy()
    nz = np.abs(hit["primitive_normals"].numpy()[:, 2])
    floor = np.isfinite(t) & (t <= max_climb + 0.1) & (nz > 0.7)
    floor_hit_z = np.where(floor, fz + max_climb - np.where(np.isfinite(t), t, 0.0), fz)
    # 2. headroom: up from the floor hit + max_climb
    rays[:, 2] = floor_hit_z + max_climb
    rays[:, 5] = 1.0
    up = rc.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
    low_ceiling = up < (agent_height - max_climb)
    # 3. obstacle slices
    obst = np.zeros((ny, nx), dtype=bool)
    V, F = scene.vertices, scene.triangles
    for z in np.arange(fz + max_climb + 0.05, fz + agent_height, 0.1):
        pts = _segment_points(_slice_segments(V, F, z), cell / 2)
        if len(pts) == 0:
            continue
        j = np.rint((pts[:, 0] - x0) / cell).astype(np.int64)
        i = np.rint((pts[:, 1] - y0) / cell).astype(np.int64)
        ok = (i >= 0) & (i < ny) & (j >= 0) & (j < nx)
        obst[i[ok], j[ok]] = True
    floor = floor.reshape(ny, nx)
    blocked = obst | low_ceiling.reshape(ny, nx) | ~floor
    dist = ndimage.distance_transform_edt(~blocked) * cell
    nav = dist > agent_radius
    if not np.any(nav):
        raise SceneError("scene has no navigable floor", scene.name,
                         f"free floor for an agent of radius {agent_radius} m and height {agent_height} m "
                         f"(floor found at z = {fz:.2f} m)", hint=Hint("up_axis"))
    g = NavGrid(navigable=nav, origin=np.array([x0, y0]), cell=cell, floor_z=fz, agent_radius=agent_radius,
                agent_height=agent_height, floor=floor, obstacles=obst | low_ceiling.reshape(ny, nx))
    cache[key] = g
    return g

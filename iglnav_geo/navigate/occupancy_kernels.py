"""The occupancy map's per-frame ray marking as a numba kernel (:meth:`OccupancyMap.update
<iglnav_geo.navigate.occupancy.OccupancyMap.update>`): the same float64 arithmetic, in the same order, as the
numpy expressions it replaces, without their ``(points, samples, 3)`` temporaries; the tests hold it to them.
Compiled on first use and cached on disk."""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def mark_rays(cam, pts, t, floor_z, agent_height, origin, cell, explored):
    """Set ``explored`` at the cell of every sample ``cam + t[k] * (pts[p] - cam)`` (the free space a ray crossed)
    that lies less than ``agent_height`` above ``floor_z``; samples off the map are ignored. Cells are
    ``(rint((y - origin[1]) / cell), rint((x - origin[0]) / cell))`` as :meth:`OccupancyMap.world_to_cell`."""
    ny, nx = explored.shape
    for p in range(pts.shape[0]):
        dx = pts[p, 0] - cam[0]
        dy = pts[p, 1] - cam[1]
        dz = pts[p, 2] - cam[2]
        for k in range(t.shape[0]):
            z = cam[2] + t[k] * dz
            if not (z - floor_z < agent_height):
                continue
            x = cam[0] + t[k] * dx
            y = cam[1] + t[k] * dy
            i = np.rint((y - origin[1]) / cell)
            j = np.rint((x - origin[0]) / cell)
            if 0 <= i < ny and 0 <= j < nx:
                explored[int(i), int(j)] = True

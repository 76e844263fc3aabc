"""Frontiers: explored free cells next to unexplored space, grouped into connected clusters."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Frontier:
    cells: np.ndarray  # (K, 2) int (row, col) in the occupancy grid
    centroid: np.ndarray  # (2,) float (row, col)

    @property
    def size(self) -> int:
        return int(len(self.cells))


def frontier_mask(explored: np.ndarray, occupied: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: explored, not occupied, with at least one unexplored 4-neighbour (the map's border counts
    as explored, so nothing outside the map is a frontier)."""
    free = explored & ~occupied
    unk = ~explored
    pad = np.pad(unk, 1, constant_values=False)
    near = pad[:-2, 1:-1] | pad[2:, 1:-1] | pad[1:-1, :-2] | pad[1:-1, 2:]
    return free & near


def find_frontiers(explored: np.ndarray, occupied: np.ndarray, min_cells: int = 5,
                   blocked: np.ndarray | None = None) -> list[Frontier]:
    """Clusters (8-connected) of frontier cells with at least ``min_cells`` cells, largest first. Cells in
    ``blocked`` (targets given up on) are left out."""
    from scipy import ndimage

    m = frontier_mask(explored, occupied)
    if blocked is not None:
        m &= ~blocked
    lab, n = ndimage.label(m, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return []
    idx = np.flatnonzero(lab.ravel())
    ids = lab.ravel()[idx]
    order = np.argsort(ids, kind="stable")
    idx, ids = idx[order], ids[order]
    splits = np.flatnonzero(np.diff(ids)) + 1
    out = []
    for grp in np.split(idx, splits):
        if len(grp) < min_cells:
            continue
        cells = np.stack(np.unravel_index(grp, m.shape), axis=1)
        out.append(Frontier(cells=cells, centroid=cells.mean(axis=0)))
    out.sort(key=lambda f: -f.size)
    return out

"""The scene embedding for the coarse search: a pillar grid of features in a gravity-aligned frame.

The grid has X x Y cells of ``cell_size`` metres in the ground plane and Z height bins of ``z_bin`` metres; each
voxel holds the *mean* feature (C channels) of the map Gaussians whose centre lies in it, and their count.
Cells live in an Open3D hash map (``(ix, iy, iz)`` -> slot), so the grid grows with the scene and is updated
incrementally: the map adds a new Gaussian's feature, moves or updates a merged one, subtracts an evicted one;
nothing is ever rebuilt from scratch. :meth:`PillarGrid.dense` exports the bounding box of occupied voxels as
``(X, Y, Z, C)`` means and ``(X, Y, Z)`` counts with the aligned-frame corner of voxel (0, 0, 0).

Gravity alignment: ``T_align`` (4x4, world -> aligned) maps world points into a frame whose +z is up. The world
frame is z-up by the project's convention; for datasets that are not (7-Scenes), pass the dataset's gravity (see
:func:`align_from_gravity`) or let :func:`estimate_alignment` estimate it from the first frame's surface normals.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.errors import DataError


@dataclass
class PillarGridConfig(ConfigBase):
    cell_size: float = 0.10   # edge of a grid cell in the ground plane (X and Y), metres
    z_bin: float = 0.10       # height of a bin, metres


def align_from_gravity(gravity_world: np.ndarray, forward_world: Optional[np.ndarray] = None) -> np.ndarray:
    """``T_align`` (world -> aligned, rotation only) that maps the gravity direction (pointing down, world frame)
    to -z. The aligned x axis is the ground projection of ``forward_world`` (default: world x, or world y if x
    is near vertical), so the yaw is deterministic."""
    g = np.asarray(gravity_world, np.float64)
    n = np.linalg.norm(g)
    if not np.isfinite(n) or n < 1e-9:
        raise DataError(f"gravity direction {g} has no length", "T_align", "a non-zero 3-vector")
    up = -g / n
    f = np.array([1.0, 0.0, 0.0]) if forward_world is None else np.asarray(forward_world, np.float64)
    f = f - up * (f @ up)
    if np.linalg.norm(f) < 1e-3:
        f = np.array([0.0, 1.0, 0.0]) - up * up[1]
    x = f / np.linalg.norm(f)
    y = np.cross(up, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, up])  # rows: aligned axes in world coordinates
    return T


def estimate_alignment(normals_world: np.ndarray, camera_down_world: np.ndarray,
                       max_angle_deg: float = 30.0, iters: int = 3) -> tuple[np.ndarray, float]:
    """Estimate gravity from surface normals: start from the camera's down axis (cameras are held roughly
    upright), take the normals within ``max_angle_deg`` of vertical (floor, tables, ceiling: up or down), and
    re-estimate the vertical as their principal direction, a few times. Returns (gravity unit vector, fraction of
    normals used); falls back to the camera's down axis when fewer than 5% of the normals are horizontal-surface
    normals."""
    nrm = np.asarray(normals_world, np.float64)
    nrm = nrm[np.all(np.isfinite(nrm), 1)]
    g = np.asarray(camera_down_world, np.float64)
    g = g / np.linalg.norm(g)
    frac = 0.0
    cos_t = np.cos(np.radians(max_angle_deg))
    for _ in range(iters):
        c = nrm @ g
        sel = nrm[np.abs(c) > cos_t]
        frac = len(sel) / max(1, len(nrm))
        if frac < 0.05:
            return np.asarray(camera_down_world, np.float64) / np.linalg.norm(camera_down_world), frac
        w, v = np.linalg.eigh(sel.T @ sel)
        new = v[:, -1]
        g = new if new @ g > 0 else -new
        cos_t = np.cos(np.radians(max(10.0, max_angle_deg / 2)))
    return g, frac


class PillarGrid:
    """Incremental X x Y x Z x C feature grid (means per voxel) over a sparse Open3D hash map of voxels."""

    def __init__(self, feature_dim: int, config: Optional[PillarGridConfig] = None,
                 T_align: Optional[np.ndarray] = None, capacity: int = 4096):
        import open3d as o3d

        self.config = config or PillarGridConfig()
        self.feature_dim = int(feature_dim)
        self.T_align = np.eye(4) if T_align is None else np.asarray(T_align, np.float64)
        self._o3d = o3d
        self._hash = o3d.core.HashMap(capacity, o3d.core.int32, (3,), o3d.core.int32, (1,))
        self.keys = np.zeros((0, 3), np.int32)      # (V, 3) voxel index per slot
        self.sums = np.zeros((0, self.feature_dim), np.float64)
        self.counts = np.zeros((0,), np.int64)

    def __len__(self) -> int:
        return int(np.count_nonzero(self.counts))

    # ------------------------------------------------------------------ cells
    def voxel_index(self, points_world: np.ndarray) -> np.ndarray:
        """``(N, 3)`` world points -> ``(N, 3)`` int32 voxel indices in the aligned frame."""
        T = self.T_align
        p = np.asarray(points_world, np.float64) @ T[:3, :3].T + T[:3, 3]
        s = np.array([self.config.cell_size, self.config.cell_size, self.config.z_bin])
        return np.floor(p / s).astype(np.int32)

    def cells_of(self, points_world: np.ndarray) -> np.ndarray:
        """Slots ``(N,)`` of the voxels holding ``points_world``, allocating new voxels as needed."""
        if len(points_world) == 0:
            return np.zeros((0,), np.int64)
        idx = self.voxel_index(points_world)
        code = pack_voxel_keys(idx)
        uniq, first, inv = np.unique(code, return_index=True, return_inverse=True)
        ukeys = idx[first]
        o3d = self._o3d
        kt = o3d.core.Tensor(ukeys)
        buf, found = self._hash.find(kt)
        found = found.numpy().astype(bool)
        slots = np.empty(len(ukeys), np.int64)
        if found.any():
            slots[found] = self._hash.value_tensor().numpy()[buf.numpy()[found], 0]
        new = ~found
        if new.any():
            n0 = len(self.keys)
            nn_ = int(new.sum())
            slots[new] = np.arange(n0, n0 + nn_)
            self._hash.insert(o3d.core.Tensor(ukeys[new]),
                              o3d.core.Tensor(slots[new].astype(np.int32)[:, None]))
            self.keys = np.concatenate([self.keys, ukeys[new]])
            self.sums = np.concatenate([self.sums, np.zeros((nn_, self.feature_dim))])
            self.counts = np.concatenate([self.counts, np.zeros(nn_, np.int64)])
        return slots[inv.reshape(-1)]

    def add(self, slots: np.ndarray, features: Optional[np.ndarray], sign: int = 1) -> None:
        """Add (sign=+1) or remove (sign=-1) Gaussians' features in their voxels."""
        if len(slots) == 0:
            return
        np.add.at(self.counts, slots, sign)
        if self.feature_dim and features is not None:
            _scatter_add(self.sums, slots, sign * np.asarray(features, np.float64))

    def update(self, slots: np.ndarray, old: np.ndarray, new: np.ndarray) -> None:
        """Replace Gaussians' features ``old`` by ``new`` in their (unchanged) voxels."""
        if len(slots) and self.feature_dim:
            _scatter_add(self.sums, slots, np.asarray(new, np.float64) - np.asarray(old, np.float64))

    # ------------------------------------------------------------------ export
    def dense(self) -> dict:
        """The bounding box of occupied voxels: features ``(X, Y, Z, C)`` (means, float32), counts ``(X, Y, Z)``,
        origin ``(3,)`` (aligned-frame corner of voxel (0, 0, 0), metres), cell_size, z_bin, T_align."""
        occ = self.counts > 0
        c = self.config
        if not occ.any():
            return {"features": np.zeros((0, 0, 0, self.feature_dim), np.float32),
                    "counts": np.zeros((0, 0, 0), np.int32), "origin": np.zeros(3),
                    "cell_size": c.cell_size, "z_bin": c.z_bin, "T_align": self.T_align}
        k = self.keys[occ]
        lo = k.min(0)
        shape = tuple(int(x) for x in k.max(0) - lo + 1)
        feats = np.zeros(shape + (self.feature_dim,), np.float32)
        counts = np.zeros(shape, np.int32)
        ii = tuple((k - lo).T)
        counts[ii] = self.counts[occ]
        if self.feature_dim:
            feats[ii] = (self.sums[occ] / self.counts[occ, None]).astype(np.float32)
        origin = lo * np.array([c.cell_size, c.cell_size, c.z_bin])
        return {"features": feats, "counts": counts, "origin": origin, "cell_size": c.cell_size,
                "z_bin": c.z_bin, "T_align": self.T_align}

    def save(self, path: Union[str, Path]) -> None:
        """``embedding.npz``: the dense export (keys as named in :meth:`dense`)."""
        from iglnav_geo.io_utils import atomic_path

        d = self.dense()
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **{k: np.asarray(v) for k, v in d.items()})

    @classmethod
    def from_points(cls, points_world: np.ndarray, features: Optional[np.ndarray], feature_dim: int,
                    config: Optional[PillarGridConfig] = None, T_align: Optional[np.ndarray] = None) -> "PillarGrid":
        """A grid built in one go from points and features (to load a map, and as the tests' reference)."""
        g = cls(feature_dim, config, T_align, capacity=max(16, len(points_world) // 8))
        g.add(g.cells_of(points_world), features)
        return g


def load_embedding(path: Union[str, Path]) -> dict:
    """Read an ``embedding.npz`` back into the dict :meth:`PillarGrid.dense` returns."""
    path = Path(path)
    if not path.is_file():
        raise DataError("embedding file not found", str(path), "an embedding.npz written by iglnav map")
    try:
        with np.load(path) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise DataError(f"cannot read embedding ({e})", str(path), "an embedding.npz written by iglnav map") from None
    need = {"features", "counts", "origin", "cell_size", "z_bin", "T_align"}
    if not need <= set(d):
        raise DataError(f"embedding lacks {', '.join(sorted(need - set(d)))}", str(path), ", ".join(sorted(need)))
    for k in ("cell_size", "z_bin"):
        d[k] = float(d[k])
    return d


def pack_voxel_keys(idx: np.ndarray) -> np.ndarray:
    """``(N, 3)`` int voxel indices (|i| < 2^20) -> ``(N,)`` int64 codes (order-free, collision-free)."""
    i = idx.astype(np.int64) + (1 << 20)
    return (i[:, 0] << 42) | (i[:, 1] << 21) | i[:, 2]


def _scatter_add(target: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    """``target[rows] += values`` with repeated rows accumulated (faster than np.add.at for 2-D)."""
    import scipy.sparse as sp

    m = int(rows.max()) + 1
    S = sp.csr_matrix((np.ones(len(rows)), (rows, np.arange(len(rows)))), shape=(m, len(rows)))
    target[:m] += S @ values

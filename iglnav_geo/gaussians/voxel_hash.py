"""The Gaussian map's voxel -> slot table: open addressing over the packed voxel codes
(:func:`~iglnav_geo.gaussians.embedding.pack_voxel_keys`), numba kernels. An ``open3d.core.HashMap`` does the same
job with an insert whose cost grows with its capacity (about 4 ms per frame at 300k voxels, plus a rehash of the
whole table each time it doubles); here a frame's lookups and inserts cost what its own voxels cost.

:class:`VoxelHash` keeps the part of the Open3D interface the map and its tests use: ``find`` (``(buffer indices,
found mask)``, with ``.numpy()``), ``insert`` (existing keys keep their value), ``erase``,
``size``; and the numpy ``lookup(keys) -> slots`` (-1: absent) the map itself calls.
"""
from __future__ import annotations

import numpy as np
from numba import njit

_EMPTY = np.int64(-1)
_GONE = np.int64(-2)  # an erased entry: probing goes on past it, an insert may take it
_MULT = np.uint64(0x9E3779B97F4A7C15)


@njit(cache=True)
def _home(code, shift):
    return np.int64((np.uint64(code) * _MULT) >> np.uint64(shift))


@njit(cache=True)
def _find(table_k, table_v, shift, codes, out):
    mask = table_k.shape[0] - 1
    for n in range(codes.shape[0]):
        c = codes[n]
        i = _home(c, shift)
        out[n] = -1
        while True:
            k = table_k[i]
            if k == c:
                out[n] = table_v[i]
                break
            if k == _EMPTY:
                break
            i = (i + 1) & mask


@njit(cache=True)
def _insert(table_k, table_v, shift, codes, vals, done):
    """Insert each absent code; ``done[n]``: it was inserted (False: already held). Returns (added, gone reused)."""
    mask = table_k.shape[0] - 1
    added = 0
    reused = 0
    for n in range(codes.shape[0]):
        c = codes[n]
        i = _home(c, shift)
        free = -1
        done[n] = True
        while True:
            k = table_k[i]
            if k == c:
                done[n] = False
                break
            if k == _EMPTY:
                break
            if k == _GONE and free < 0:
                free = i
            i = (i + 1) & mask
        if not done[n]:
            continue
        if free >= 0:
            i = free
            reused += 1
        table_k[i] = c
        table_v[i] = vals[n]
        added += 1
    return added, reused


@njit(cache=True)
def _erase(table_k, shift, codes, done):
    mask = table_k.shape[0] - 1
    removed = 0
    for n in range(codes.shape[0]):
        c = codes[n]
        i = _home(c, shift)
        done[n] = False
        while True:
            k = table_k[i]
            if k == c:
                table_k[i] = _GONE
                done[n] = True
                removed += 1
                break
            if k == _EMPTY:
                break
            i = (i + 1) & mask
    return removed


class _Array:
    """A numpy array behind the ``.numpy()`` of an Open3D tensor (what :meth:`VoxelHash.find` returns)."""

    def __init__(self, a: np.ndarray):
        self._a = a

    def numpy(self) -> np.ndarray:
        return self._a


class VoxelHash:
    """Integer voxel keys ``(N, 3)`` -> int slots (see the module docstring). Kept at most half full (entries
    plus erased ones); growing rehashes the live entries into a table twice the size."""

    def __init__(self, capacity: int = 1 << 14):
        self._alloc(max(16, 1 << int(np.ceil(np.log2(max(2 * capacity, 2))))))
        self._size = 0

    def _alloc(self, cap: int) -> None:
        self._k = np.full(cap, _EMPTY, np.int64)
        self._v = np.zeros(cap, np.int64)
        self._shift = 64 - int(cap).bit_length() + 1
        self._gone = 0

    @staticmethod
    def codes(keys) -> np.ndarray:
        """The packed codes of ``keys (N, 3)``; a key outside +-2^20 voxels cannot be packed (DataError)."""
        from iglnav_geo.errors import DataError
        from iglnav_geo.gaussians.embedding import pack_voxel_keys

        k = np.asarray(keys.numpy() if hasattr(keys, "numpy") else keys).reshape(-1, 3)
        if len(k) and int(np.abs(k.astype(np.int64)).max()) >= 1 << 20:
            raise DataError(f"a voxel index of {int(np.abs(k.astype(np.int64)).max())}", "the Gaussian map's voxel "
                            "hash", "voxel indices within +-2^20 (a map within 2^20 voxel sizes of its origin)")
        return pack_voxel_keys(k)

    def size(self) -> int:
        return self._size

    def capacity(self) -> int:
        return len(self._k)

    def lookup(self, keys) -> np.ndarray:
        """Slot of each key ``(N,)`` int64, -1 where absent."""
        codes = self.codes(keys)
        out = np.empty(len(codes), np.int64)
        _find(self._k, self._v, self._shift, codes, out)
        return out

    def find(self, keys):
        """Open3D's ``find``: ``(buffer indices, found mask)``, each with ``.numpy()``; here the buffer index of
        a key is its value (its slot)."""
        s = self.lookup(keys)
        return _Array(np.maximum(s, 0)), _Array(s >= 0)

    def insert(self, keys, values) -> np.ndarray:
        """Insert the absent keys with their ``values`` ``(N,)`` / ``(N, 1)``; returns the mask of those inserted."""
        codes = self.codes(keys)
        vals = np.asarray(values.numpy() if hasattr(values, "numpy") else values, np.int64).reshape(-1)
        need = self._size + self._gone + len(codes)
        if 2 * need > len(self._k):
            self._rehash(need)
        done = np.empty(len(codes), np.bool_)
        added, reused = _insert(self._k, self._v, self._shift, codes, vals, done)
        self._size += int(added)
        self._gone -= int(reused)
        return done

    def erase(self, keys) -> np.ndarray:
        codes = self.codes(keys)
        done = np.empty(len(codes), np.bool_)
        removed = int(_erase(self._k, self._shift, codes, done))
        self._size -= removed
        self._gone += removed
        return done

    def _rehash(self, need: int) -> None:
        live = self._k >= 0
        codes, vals = self._k[live], self._v[live]
        cap = len(self._k)
        while 2 * max(need - self._gone, len(codes)) > cap:
            cap *= 2
        self._alloc(cap)
        done = np.empty(len(codes), np.bool_)
        _insert(self._k, self._v, self._shift, codes, vals, done)

"""Icosphere directions and the paper's camera-direction model (numpy, float64).

IGL-Nav's coarse search describes a goal camera by the unit direction ``d`` of its optical axis, sampled on an
icosphere, with roll fixed to 0 (the photo's top edge is parallel to the ground). Conventions (DESIGN.md):

* world z-up; ``yaw = atan2(d_y, d_x)`` about world +z (0 looks along world +x, pi/2 along +y);
  ``pitch = asin(d_z)``, positive looking up, in ``[-pi/2, pi/2]``;
* camera frame OpenCV (x right, y down, z forward). ``R_world_cam`` has columns (x_cam, y_cam, z_cam) in world
  coordinates: ``z_cam = d``; ``x_cam = (sin yaw, -cos yaw, 0)`` is horizontal (roll 0);
  ``y_cam = z_cam x x_cam = (sin p cos y, sin p sin y, -cos p)`` points down (negative world z) for |pitch| < pi/2;
* roll is the rotation about the camera's own +z (optical) axis that takes the roll-free frame to the actual one:
  ``R_world_cam = rotation_from_pitch_yaw(pitch, yaw) @ Rz(roll)``.

Straight up / down (``|d_xy| < VERTICAL_EPS``): the yaw of ``d`` is undefined. ``direction_to_pitch_yaw`` then
returns yaw 0 (so ``rotation_from_direction`` gives the camera x axis ``(0, -1, 0)``), and ``pitch_yaw_from_rotation``
reads the yaw off the camera x axis instead and reports roll 0 (any camera looking straight up or down has a
horizontal x axis). ``rotation_from_pitch_yaw`` itself is defined everywhere, vertical pitch included.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from iglnav_geo.errors import PoseError

VERTICAL_EPS = 1e-9  # |d_xy| below this: the direction counts as straight up / down (yaw undefined)

__all__ = [
    "icosphere", "icosphere_edges", "icosahedron", "num_vertices", "nearest_direction",
    "pitch_yaw_to_direction", "direction_to_pitch_yaw", "rotation_from_pitch_yaw", "rotation_from_direction",
    "pitch_yaw_from_rotation", "VERTICAL_EPS",
]


# ---------------------------------------------------------------------------------------------------- icosphere
def num_vertices(level: int) -> int:
    """Vertex count of the level-``level`` icosphere: ``10 * 4**level + 2`` (12, 42, 162, 642, 2562, ...)."""
    return 10 * 4 ** int(level) + 2


def icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """The regular icosahedron: vertices ``(12, 3)`` on the unit sphere, faces ``(20, 3)`` counter-clockwise seen
    from outside (``cross(b - a, c - a)`` points away from the centre)."""
    p = (1.0 + np.sqrt(5.0)) / 2.0
    V = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0],
                  [0, -1, p], [0, 1, p], [0, -1, -p], [0, 1, -p],
                  [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], dtype=np.float64)
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
                  [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
                  [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                  [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)
    return V, _orient_outward(V, F)


def _orient_outward(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Flip faces whose normal points inward (for a convex mesh around the origin)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c) < 0
    F = F.copy()
    F[inward] = F[inward][:, ::-1]
    return F


def _subdivide(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split every triangle into four at its edge midpoints (projected to the sphere); keeps the orientation."""
    n_f = len(F)
    edges = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])          # (3F, 2): ab, bc, ca
    uniq, inv = np.unique(np.sort(edges, axis=1), axis=0, return_inverse=True)  # each edge once
    mid = V[uniq[:, 0]] + V[uniq[:, 1]]
    mid /= np.linalg.norm(mid, axis=1, keepdims=True)
    idx = inv.reshape(-1) + len(V)
    ab, bc, ca = idx[:n_f], idx[n_f:2 * n_f], idx[2 * n_f:]
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    F2 = np.concatenate([np.stack([a, ab, ca], 1), np.stack([b, bc, ab], 1),
                         np.stack([c, ca, bc], 1), np.stack([ab, bc, ca], 1)])
    return np.concatenate([V, mid]), F2


@lru_cache(maxsize=16)
def _icosphere_cached(level: int) -> tuple[np.ndarray, np.ndarray]:
    V, F = icosahedron()
    for _ in range(level):
        V, F = _subdivide(V, F)
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    V.setflags(write=False)
    F.setflags(write=False)
    return V, F


def icosphere(level: int) -> tuple[np.ndarray, np.ndarray]:
    """Level-``level`` icosphere by midpoint subdivision of the icosahedron.

    Returns ``vertices (V, 3)`` float64 unit vectors and ``faces (F, 3)`` int64 (counter-clockwise seen from
    outside), ``V = 10 * 4**level + 2``, ``F = 20 * 4**level``. Deterministic; the first ``num_vertices(g)`` vertices
    of level ``g + 1`` are the level-``g`` vertices. Results are cached; the caller gets fresh writable copies.
    """
    if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or not 0 <= level <= 8:
        raise ValueError(f"icosphere level must be an integer in [0, 8], got {level!r}")
    V, F = _icosphere_cached(int(level))
    return V.copy(), F.copy()


def icosphere_edges(level: int) -> np.ndarray:
    """Unique undirected edges ``(E, 2)`` (``E = 30 * 4**level``) of :func:`icosphere`, sorted pairs ``i < j``."""
    _, F = icosphere(level)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def nearest_direction(d: np.ndarray, level: int) -> np.ndarray:
    """Index ``(...)`` of the level-``level`` icosphere vertex closest (largest cosine) to direction(s) ``(..., 3)``."""
    V, _ = _icosphere_cached(int(level))
    d = np.asarray(d, dtype=np.float64)
    return np.argmax(d @ V.T, axis=-1)


# ---------------------------------------------------------------------------------------------------- directions
def _half_open(a: np.ndarray) -> np.ndarray:
    """Map atan2's closed [-pi, pi] (-pi from a negative zero / rounding) to (-pi, pi]."""
    return np.where(a <= -np.pi, a + 2.0 * np.pi, a)


def pitch_yaw_to_direction(pitch, yaw) -> np.ndarray:
    """``pitch (...)``, ``yaw (...)`` radians -> unit direction ``(..., 3)`` = (cos p cos y, cos p sin y, sin p)."""
    p, y = np.broadcast_arrays(np.asarray(pitch, dtype=np.float64), np.asarray(yaw, dtype=np.float64))
    cp = np.cos(p)
    return np.stack([cp * np.cos(y), cp * np.sin(y), np.sin(p)], axis=-1)


def _unit(d: np.ndarray, where: str) -> np.ndarray:
    d = np.asarray(d, dtype=np.float64)
    if d.shape[-1:] != (3,):
        raise PoseError(f"direction has shape {d.shape}", where, "(..., 3) vectors")
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    if not np.all(np.isfinite(d)) or np.any(n < 1e-12):
        raise PoseError("direction is zero or not finite", where, "non-zero finite 3-vectors")
    return d / n


def direction_to_pitch_yaw(d) -> tuple[np.ndarray, np.ndarray]:
    """Direction(s) ``(..., 3)`` (normalised here) -> ``(pitch (...), yaw (...))`` radians.

    ``yaw`` in ``(-pi, pi]``; ``pitch`` in ``[-pi/2, pi/2]``. Straight up / down gives yaw 0.
    Scalars (0-d arrays cast to float) for a single ``(3,)`` input.
    """
    d = _unit(d, "direction_to_pitch_yaw")
    h = np.hypot(d[..., 0], d[..., 1])
    pitch = np.arctan2(d[..., 2], h)  # = asin(d_z), accurate near +-pi/2
    yaw = _half_open(np.where(h < VERTICAL_EPS, 0.0, np.arctan2(d[..., 1], d[..., 0])))
    if d.ndim == 1:
        return float(pitch), float(yaw)
    return pitch, yaw


def rotation_from_pitch_yaw(pitch, yaw) -> np.ndarray:
    """Roll-free camera orientation ``R_world_cam (..., 3, 3)`` looking along ``pitch_yaw_to_direction(pitch, yaw)``.

    Columns: x_cam = (sin y, -cos y, 0) (horizontal), y_cam = (sin p cos y, sin p sin y, -cos p) (image down),
    z_cam = (cos p cos y, cos p sin y, sin p) (optical axis). Proper rotation (det +1) for every pitch and yaw.
    """
    p, y = np.broadcast_arrays(np.asarray(pitch, dtype=np.float64), np.asarray(yaw, dtype=np.float64))
    cp, sp, cy, sy = np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    x = np.stack([sy, -cy, np.zeros_like(p)], axis=-1)
    yv = np.stack([sp * cy, sp * sy, -cp], axis=-1)
    z = np.stack([cp * cy, cp * sy, sp], axis=-1)
    return np.stack([x, yv, z], axis=-1)


def rotation_from_direction(d) -> np.ndarray:
    """Roll-free ``R_world_cam (..., 3, 3)`` whose camera z axis is the (normalised) direction ``d (..., 3)``.

    Straight up / down: camera x axis ``(0, -1, 0)`` (yaw 0), deterministic.
    """
    d = _unit(d, "rotation_from_direction")
    h = np.hypot(d[..., 0], d[..., 1])
    vertical = h < VERTICAL_EPS
    hs = np.where(vertical, 1.0, h)
    x = np.stack([np.where(vertical, 0.0, d[..., 1] / hs), np.where(vertical, -1.0, -d[..., 0] / hs),
                  np.zeros_like(h)], axis=-1)
    y = np.cross(d, x)  # unit: d and x are orthonormal
    return np.stack([x, y, d], axis=-1)


def pitch_yaw_from_rotation(R_world_cam) -> tuple:
    """``R_world_cam (..., 3, 3)`` -> ``(pitch, yaw, roll)`` radians with
    ``R_world_cam == rotation_from_pitch_yaw(pitch, yaw) @ Rz(roll)``, roll in ``(-pi, pi]``.

    A camera whose photo's top edge is parallel to the ground has roll 0 (image up is world up) or roll pi
    (upside down). Looking straight up / down, the yaw is read from the camera x axis and roll is 0.
    Floats for a single ``(3, 3)`` input.
    """
    R = np.asarray(R_world_cam, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise PoseError(f"rotation has shape {R.shape}", "pitch_yaw_from_rotation", "(..., 3, 3) matrices")
    z = R[..., :, 2] / np.linalg.norm(R[..., :, 2], axis=-1, keepdims=True)
    x = R[..., :, 0]
    h = np.hypot(z[..., 0], z[..., 1])
    vertical = h < VERTICAL_EPS
    pitch = np.arctan2(z[..., 2], h)
    yaw = _half_open(np.where(vertical, np.arctan2(x[..., 0], -x[..., 1]), np.arctan2(z[..., 1], z[..., 0])))
    R0 = rotation_from_pitch_yaw(pitch, yaw)
    # Rz(roll) = R0^T R: its first column is (cos roll, sin roll, 0) = (x0 . x, y0 . x, z0 . x)
    c = np.einsum("...i,...i->...", R0[..., :, 0], x)
    s = np.einsum("...i,...i->...", R0[..., :, 1], x)
    roll = _half_open(np.where(vertical, 0.0, np.arctan2(s, c)))
    if R.ndim == 2:
        return float(pitch), float(yaw), float(roll)
    return pitch, yaw, roll

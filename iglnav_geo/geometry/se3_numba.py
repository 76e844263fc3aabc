"""Numba twins of the :mod:`.se3` pieces the CPU kernels need inside ``@njit`` loops (scalar in, scalar out).

Import it explicitly (``from iglnav_geo.geometry import se3_numba``): it pulls numba in. The functions inline into
the calling kernel (``inline="always"``), so they cost nothing over writing the formula out in place; the tests
hold them to :func:`.se3.quat_wxyz_to_rot` and :func:`.se3_torch.quat_wxyz_to_rot`.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def unit_quat_wxyz(qw, qx, qy, qz):
    """Gaussian-order quaternion (any norm) -> ``(qw, qx, qy, qz, norm)`` normalised, norm clamped at 1e-12."""
    n = max(math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz), 1e-12)
    return qw / n, qx / n, qy / n, qz / n, n


@njit(cache=True, inline="always")
def unit_quat_wxyz_to_rot(qw, qx, qy, qz):
    """Unit Gaussian-order quaternion -> ``(3, 3)`` float64 rotation (column j: local axis j in the parent)."""
    R = np.empty((3, 3))
    R[0, 0] = 1 - 2 * (qy * qy + qz * qz)
    R[0, 1] = 2 * (qx * qy - qw * qz)
    R[0, 2] = 2 * (qx * qz + qw * qy)
    R[1, 0] = 2 * (qx * qy + qw * qz)
    R[1, 1] = 1 - 2 * (qx * qx + qz * qz)
    R[1, 2] = 2 * (qy * qz - qw * qx)
    R[2, 0] = 2 * (qx * qz - qw * qy)
    R[2, 1] = 2 * (qy * qz + qw * qx)
    R[2, 2] = 1 - 2 * (qx * qx + qy * qy)
    return R


@njit(cache=True)
def quat_wxyz_to_rot(quat_wxyz):
    """``(N, 4)`` Gaussian-order quaternions (any norm) -> ``(N, 3, 3)`` (for the tests and plain callers)."""
    out = np.empty((quat_wxyz.shape[0], 3, 3))
    for i in range(quat_wxyz.shape[0]):
        qw, qx, qy, qz, _ = unit_quat_wxyz(quat_wxyz[i, 0], quat_wxyz[i, 1], quat_wxyz[i, 2], quat_wxyz[i, 3])
        out[i] = unit_quat_wxyz_to_rot(qw, qx, qy, qz)
    return out

"""Rigid and similarity alignment of point sets and pose trajectories (one implementation: Kabsch / Umeyama).

``fit_similarity(src, dst)`` is the least-squares ``(R, t, s)`` with ``dst ~= s R src + t`` (Umeyama 1991; ``s = 1``
unless ``with_scale``): the rotation from the SVD of the centred cross-covariance with the reflection removed.
``rigid_fit`` is the same fit as a 4x4 pose, ``rigid_fit_batch`` many small fits at once (RANSAC),
``apply_similarity`` moves camera-to-world poses by a fit, ``align_trajectory`` fits and moves in one call.
"""
from __future__ import annotations

import numpy as np

from iglnav_geo.geometry.se3 import make_pose


def fit_similarity(src: np.ndarray, dst: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares ``(R (3, 3), t (3,), s)`` with ``dst ~= s R src + t``; ``src, dst``: ``(N, 3)``, N >= 3."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(xs.T @ xd)               # H = sum xs xd^T = U S V^T; R = V D U^T
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    s = float(np.trace(np.diag(S) @ D) / (xs ** 2).sum()) if with_scale else 1.0
    return R, mu_d - s * R @ mu_s, s


def rigid_fit(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rigid ``T`` (4, 4) minimising ``sum |T p_i - q_i|^2`` (p, q (N, 3), N >= 3)."""
    R, t, _ = fit_similarity(p, q)
    return make_pose(R, t)


def rigid_fit_batch(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rigid_fit` for a batch of point sets ``p``, ``q`` (B, K, 3): rotations (B, 3, 3), translations (B, 3)."""
    mp, mq = p.mean(1, keepdims=True), q.mean(1, keepdims=True)
    U, _, Vt = np.linalg.svd(np.einsum("bki,bkj->bij", p - mp, q - mq))
    d = np.sign(np.linalg.det(np.einsum("bji,bkj->bik", Vt, U)))       # det(V U^T)
    D = np.zeros((len(p), 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.einsum("bji,bjk,blk->bil", Vt, D, U)                         # V D U^T
    t = mq[:, 0] - np.einsum("bij,bj->bi", R, mp[:, 0])
    return R, t


def apply_similarity(R: np.ndarray, t: np.ndarray, s: float, T: np.ndarray) -> np.ndarray:
    """Poses ``(N, 4, 4)`` camera-to-world moved by ``x -> s R x + t`` (rotation and position; still rigid)."""
    out = np.array(T, dtype=np.float64, copy=True)
    out[:, :3, :3] = R @ out[:, :3, :3]
    out[:, :3, 3] = s * out[:, :3, 3] @ R.T + t
    return out


def align_trajectory(est: np.ndarray, gt: np.ndarray, scale: bool = False) -> np.ndarray:
    """``est`` (N, 4, 4) moved (and scaled when ``scale``) onto ``gt`` by the fit of the positions."""
    est = np.asarray(est, np.float64)
    R, t, s = fit_similarity(est[:, :3, 3], np.asarray(gt, np.float64)[:, :3, 3], with_scale=scale)
    return apply_similarity(R, t, s, est)

"""Trajectory metrics, pure numpy (after evo's ``core.metrics``): ATE with Umeyama/Horn alignment and RPE.

Poses are ``(N, 4, 4)`` camera-to-world; estimate and ground truth are already associated (row i of one belongs to
row i of the other). ``ate_rmse`` aligns like ``evo_ape tum gt est -a`` (SE(3), no scale unless ``scale=True``);
``rpe`` compares relative motions over ``delta`` frames like ``evo_rpe tum gt est --delta 1 --delta_unit f``.
"""
from __future__ import annotations

import numpy as np

from iglnav_geo.errors import PoseError
from iglnav_geo.geometry.align import align_trajectory as _align
from iglnav_geo.geometry.align import fit_similarity
from iglnav_geo.geometry.se3 import inverse, rotation_angle


def _check_pair(est: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    est = np.asarray(est, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if est.ndim != 3 or est.shape[1:] != (4, 4) or gt.shape != est.shape:
        raise PoseError(f"trajectories have shapes {est.shape} and {gt.shape}", "trajectory metrics",
                        "two (N, 4, 4) pose arrays of the same length")
    if len(est) < 2:
        raise PoseError(f"trajectory has {len(est)} poses", "trajectory metrics", "at least 2 poses")
    if not (np.all(np.isfinite(est)) and np.all(np.isfinite(gt))):
        raise PoseError("trajectory holds NaN or infinite values", "trajectory metrics", "finite poses")
    return est, gt


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares ``(R, t, s)`` with ``dst ~= s R src + t`` (Umeyama 1991). ``src, dst``: ``(N, 3)``."""
    return fit_similarity(src, dst, with_scale)


def align_trajectory(est: np.ndarray, gt: np.ndarray, scale: bool = False) -> np.ndarray:
    """``est`` moved (and scaled when ``scale``) onto ``gt`` by the Umeyama fit of the positions. ``(N, 4, 4)``."""
    est, gt = _check_pair(est, gt)
    return _align(est, gt, scale)


def ate_errors(est: np.ndarray, gt: np.ndarray, align: bool = True, scale: bool = False) -> np.ndarray:
    """Per-pose position errors (m) after alignment, ``(N,)``."""
    est, gt = _check_pair(est, gt)
    if align:
        est = align_trajectory(est, gt, scale=scale)
    return np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)


def ate_rmse(est: np.ndarray, gt: np.ndarray, align: bool = True, scale: bool = False) -> float:
    """Absolute trajectory error, RMSE of positions in metres, after SE(3) (or Sim(3)) Umeyama alignment."""
    e = ate_errors(est, gt, align=align, scale=scale)
    return float(np.sqrt(np.mean(e**2)))


def rpe_errors(est: np.ndarray, gt: np.ndarray, delta: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Relative pose errors over ``delta`` frames: ``(translation m (M,), rotation rad (M,))``.

    ``E_i = (G_i^-1 G_{i+d})^-1 (P_i^-1 P_{i+d})`` as evo's ``RPE`` (no alignment needed: it is frame-invariant).
    """
    est, gt = _check_pair(est, gt)
    delta = int(delta)
    if delta < 1 or delta >= len(est):
        raise PoseError(f"RPE delta {delta} with {len(est)} poses", "trajectory metrics",
                        "1 <= delta < number of poses")
    d_est = inverse(est[:-delta]) @ est[delta:]
    d_gt = inverse(gt[:-delta]) @ gt[delta:]
    E = inverse(d_gt) @ d_est
    return np.linalg.norm(E[:, :3, 3], axis=1), rotation_angle(E[:, :3, :3])


def rpe(est: np.ndarray, gt: np.ndarray, delta: int = 1, part: str = "trans") -> float:
    """RMSE of the relative pose error over ``delta`` frames: metres (``part="trans"``) or radians (``"rot"``)."""
    et, er = rpe_errors(est, gt, delta)
    if part not in ("trans", "rot"):
        raise PoseError(f"unknown RPE part '{part}'", "rpe", "'trans' or 'rot'")
    e = et if part == "trans" else er
    return float(np.sqrt(np.mean(e**2)))


def path_length(poses: np.ndarray) -> float:
    """Length in metres of the polyline through the positions of ``(N, 4, 4)`` poses."""
    p = np.asarray(poses, dtype=np.float64)[:, :3, 3]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0

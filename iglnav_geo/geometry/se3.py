"""SE(3) / SO(3) in numpy (float64). Poses are 4x4 ``T_a_b`` (maps points in frame b to frame a).

Quaternions use TUM order ``(qx, qy, qz, qw)`` everywhere in this module; a tangent vector is ``(rho, phi)``:
translation part first, rotation part second (gtsam's Pose3 orders rotation first: swap halves at that boundary).
"""
from __future__ import annotations

import numpy as np

from iglnav_geo.errors import PoseError

ORTHONORMAL_TOL = 1e-3  # max |R^T R - I| entry and |det R - 1| accepted for an input rotation


def hat(w: np.ndarray) -> np.ndarray:
    """``(..., 3)`` -> ``(..., 3, 3)`` skew-symmetric matrices."""
    w = np.asarray(w, dtype=np.float64)
    O = np.zeros(w.shape[:-1] + (3, 3))
    O[..., 0, 1], O[..., 0, 2] = -w[..., 2], w[..., 1]
    O[..., 1, 0], O[..., 1, 2] = w[..., 2], -w[..., 0]
    O[..., 2, 0], O[..., 2, 1] = -w[..., 1], w[..., 0]
    return O


def vee(W: np.ndarray) -> np.ndarray:
    W = np.asarray(W, dtype=np.float64)
    return np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues: ``(..., 3)`` axis-angle -> ``(..., 3, 3)`` rotation."""
    phi = np.asarray(phi, dtype=np.float64)
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    K = hat(phi)
    K2 = K @ K
    small = theta < 1e-8
    t = np.where(small, 1.0, theta)
    A = np.where(small, 1.0 - theta**2 / 6.0, np.sin(t) / t)
    B = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t)) / t**2)
    return np.eye(3) + A * K + B * K2


def so3_log(R: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotation -> ``(..., 3)`` axis-angle with angle in [0, pi]. Stable near 0 and pi."""
    R = np.asarray(R, dtype=np.float64)
    q = rot_to_quat(R)  # via quaternion: robust everywhere
    return quat_to_rotvec(q)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[..., 3:4] < 0, -q, q)  # w >= 0 -> angle in [0, pi]
    v = q[..., :3]
    s = np.linalg.norm(v, axis=-1)
    w = q[..., 3]
    angle = 2.0 * np.arctan2(s, w)
    small = s < 1e-12
    scale = np.where(small, 2.0 / np.maximum(w, 1e-300), angle / np.where(small, 1.0, s))
    return v * scale[..., None]


def rotvec_to_quat(phi: np.ndarray) -> np.ndarray:
    phi = np.asarray(phi, dtype=np.float64)
    theta = np.linalg.norm(phi, axis=-1)
    half = theta / 2.0
    small = theta < 1e-8
    k = np.where(small, 0.5 - theta**2 / 48.0, np.sin(half) / np.where(small, 1.0, theta))
    return np.concatenate([phi * k[..., None], np.cos(half)[..., None]], axis=-1)


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """TUM-order quaternion ``(..., 4)`` = (qx, qy, qz, qw) -> ``(..., 3, 3)``. The input is normalised."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-12) or not np.all(np.isfinite(q)):
        raise PoseError("quaternion has zero norm or is not finite", "quat_to_rot", "a unit quaternion")
    x, y, z, w = np.moveaxis(q / n, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` -> TUM-order ``(..., 4)`` (qx, qy, qz, qw) with qw >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    q = np.empty((R.shape[0], 4))
    tr = np.trace(R, axis1=1, axis2=2)
    for i in range(R.shape[0]):
        m = R[i]
        if tr[i] > 0:
            s = np.sqrt(tr[i] + 1.0) * 2
            q[i] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
            q[i] = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
        elif m[1, 1] > m[2, 2]:
            s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
            q[i] = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
        else:
            s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
            q[i] = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    return q.reshape(batch + (4,))


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of ``(..., 4, 4)`` rigid transforms."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -(Rt @ t[..., None])[..., 0]
    Ti[..., 3, 3] = 1.0
    return Ti


def transform_points(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply ``(4, 4)`` to ``(N, 3)`` points."""
    T = np.asarray(T, dtype=np.float64)
    return np.asarray(p, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def _left_jacobian(phi: np.ndarray) -> np.ndarray:
    theta = np.linalg.norm(phi)
    K = hat(phi)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return (np.eye(3) + (1 - np.cos(theta)) / theta**2 * K + (theta - np.sin(theta)) / theta**3 * K @ K)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Tangent ``(6,)`` = (rho, phi) -> 4x4. ``T = [[exp(phi), J(phi) rho], [0, 1]]``."""
    xi = np.asarray(xi, dtype=np.float64).reshape(6)
    rho, phi = xi[:3], xi[3:]
    return make_pose(so3_exp(phi), _left_jacobian(phi) @ rho)


def se3_log(T: np.ndarray) -> np.ndarray:
    """4x4 -> tangent ``(6,)`` = (rho, phi)."""
    T = np.asarray(T, dtype=np.float64)
    phi = so3_log(T[:3, :3])
    rho = np.linalg.solve(_left_jacobian(phi), T[:3, 3])
    return np.concatenate([rho, phi])


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle (radians) of rotation(s) ``(..., 3, 3)``."""
    R = np.asarray(R, dtype=np.float64)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def pose_error(T_est: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    """(translation error in metres, rotation error in radians) between two poses."""
    dT = inverse(T_ref) @ T_est
    return float(np.linalg.norm(T_est[:3, 3] - T_ref[:3, 3])), float(rotation_angle(dT[:3, :3]))


def orthonormality_error(R: np.ndarray) -> float:
    R = np.asarray(R, dtype=np.float64)
    return float(max(np.abs(R.T @ R - np.eye(3)).max(), abs(np.linalg.det(R) - 1.0)))


def validate_pose(T: np.ndarray, where: str = "pose", tol: float = ORTHONORMAL_TOL) -> np.ndarray:
    """Check a 4x4 input pose: finite, last row (0 0 0 1), rotation orthonormal within ``tol``.

    Returns the pose with its rotation re-orthonormalised (nearest rotation by SVD), float64.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise PoseError(f"pose has shape {T.shape}", where, "a 4x4 matrix")
    if not np.all(np.isfinite(T)):
        raise PoseError("pose holds NaN or infinite values", where, "finite numbers")
    if np.abs(T[3] - np.array([0, 0, 0, 1.0])).max() > 1e-6:
        raise PoseError(f"pose last row is {T[3].tolist()}", where, "0 0 0 1")
    err = orthonormality_error(T[:3, :3])
    if err > tol:
        raise PoseError(f"pose rotation is not orthonormal (error {err:.2g})", where,
                        f"an orthonormal rotation with det +1 (tolerance {tol:g})")
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = T.copy()
    out[:3, :3] = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    return out


def pose_from_tum(values) -> np.ndarray:
    """``tx ty tz qx qy qz qw`` (7 values) -> 4x4."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size != 7:
        raise PoseError(f"TUM pose has {v.size} values", "pose", "tx ty tz qx qy qz qw")
    return make_pose(quat_to_rot(v[3:]), v[:3])


def pose_to_tum(T: np.ndarray) -> np.ndarray:
    """4x4 -> ``(7,)`` ``tx ty tz qx qy qz qw``."""
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([T[:3, 3], rot_to_quat(T[:3, :3])])


def interpolate(T0: np.ndarray, T1: np.ndarray, s: float) -> np.ndarray:
    """Pose at fraction ``s`` from ``T0`` to ``T1``: slerp on rotation, linear on translation."""
    R = T0[:3, :3] @ so3_exp(s * so3_log(T0[:3, :3].T @ T1[:3, :3]))
    t = (1 - s) * T0[:3, 3] + s * T1[:3, 3]
    return make_pose(R, t)

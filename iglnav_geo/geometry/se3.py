"""SE(3) / SO(3) in numpy (float64). Poses are 4x4 ``T_a_b`` (maps points in frame b to frame a).

Quaternions: poses and TUM files use ``quat_xyzw = (qx, qy, qz, qw)``; Gaussians and the 3DGS PLY use
``quat_wxyz = (qw, qx, qy, qz)``. Every function here names the order it takes or returns (``quat_to_rot`` and
``rot_to_quat`` are xyzw, ``quat_wxyz_to_rot`` and ``rot_to_quat_wxyz`` wxyz); a tangent vector is ``(rho, phi)``:
translation part first, rotation part second (gtsam's Pose3 orders rotation first: swap halves at that boundary).
``se3_exp(xi) = [[so3_exp(phi), J(phi) rho], [0, 1]]`` with ``J`` the left Jacobian of SO(3); a right perturbation
``T @ se3_exp(xi)`` moves the pose in its own (camera) frame. Every function broadcasts over leading batch axes
``(...)`` unless its docstring says otherwise; :mod:`iglnav_geo.geometry.se3_torch` mirrors them in torch.
"""
from __future__ import annotations

import numpy as np

from iglnav_geo.errors import PoseError

ORTHONORMAL_TOL = 1e-3  # max |R^T R - I| entry and |det R - 1| accepted for an input rotation

_SMALL_AB = 1e-6  # theta^2 below this: Taylor for sin(t)/t and (1-cos t)/t^2 (next term ~ t^6/5040)
_SMALL_CD = 1e-2  # theta^2 below this: Taylor for (t-sin t)/t^3 and the V^-1 coefficient (next term ~ t^8/4e7)


def hat(w: np.ndarray) -> np.ndarray:
    """``(..., 3)`` -> ``(..., 3, 3)`` skew-symmetric matrices."""
    w = np.asarray(w, dtype=np.float64)
    W = np.zeros(w.shape[:-1] + (3, 3))
    W[..., 0, 1], W[..., 0, 2] = -w[..., 2], w[..., 1]
    W[..., 1, 0], W[..., 1, 2] = w[..., 2], -w[..., 0]
    W[..., 2, 0], W[..., 2, 1] = -w[..., 1], w[..., 0]
    return W


def vee(W: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` skew-symmetric -> ``(..., 3)``."""
    W = np.asarray(W, dtype=np.float64)
    return np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)


def _coeffs(theta2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stable ``A = sin t / t``, ``B = (1 - cos t) / t^2``, ``C = (t - sin t) / t^3`` and
    ``D = (1 - A / (2 B)) / t^2 = 1/t^2 - cot(t/2) / (2 t)`` from ``theta2 = t^2`` (any shape)."""
    t2 = np.asarray(theta2, dtype=np.float64)
    small_ab = t2 < _SMALL_AB
    small_cd = t2 < _SMALL_CD
    t = np.sqrt(np.where(small_ab, 1.0, t2))
    A = np.where(small_ab, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(t) / t)
    h = np.sin(t / 2.0) / (t / 2.0)
    B = np.where(small_ab, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 0.5 * h * h)
    tc = np.sqrt(np.where(small_cd, 1.0, t2))
    C = np.where(small_cd, 1.0 / 6.0 - t2 / 120.0 + t2 ** 2 / 5040.0 - t2 ** 3 / 362880.0,
                 (tc - np.sin(tc)) / tc ** 3)
    D = np.where(small_cd, 1.0 / 12.0 + t2 / 720.0 + t2 ** 2 / 30240.0 + t2 ** 3 / 1209600.0,
                 1.0 / tc ** 2 - np.cos(tc / 2.0) / (2.0 * tc * np.sin(tc / 2.0)))
    return A, B, C, D


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues: ``(..., 3)`` axis-angle -> ``(..., 3, 3)`` rotation."""
    phi = np.asarray(phi, dtype=np.float64)
    A, B, _, _ = _coeffs(np.sum(phi * phi, axis=-1))
    K = hat(phi)
    return np.eye(3) + A[..., None, None] * K + B[..., None, None] * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotation -> ``(..., 3)`` axis-angle with angle in [0, pi]. Stable near 0 and pi."""
    R = np.asarray(R, dtype=np.float64)
    q = rot_to_quat(R)  # via quaternion: robust everywhere
    return quat_to_rotvec(q)


def quat_to_rotvec(quat_xyzw: np.ndarray) -> np.ndarray:
    """TUM-order quaternion ``(..., 4)`` (normalised here) -> axis-angle ``(..., 3)``, angle in [0, pi]."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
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
    """Axis-angle ``(..., 3)`` -> TUM-order quaternion ``(..., 4)`` (w >= 0 for angles <= pi)."""
    phi = np.asarray(phi, dtype=np.float64)
    theta = np.linalg.norm(phi, axis=-1)
    half = theta / 2.0
    small = theta < 1e-8
    k = np.where(small, 0.5 - theta**2 / 48.0, np.sin(half) / np.where(small, 1.0, theta))
    return np.concatenate([phi * k[..., None], np.cos(half)[..., None]], axis=-1)


def quat_to_rot(quat_xyzw: np.ndarray) -> np.ndarray:
    """TUM-order quaternion ``(..., 4)`` = (qx, qy, qz, qw) -> ``(..., 3, 3)``. The input is normalised."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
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
    """``(..., 3, 3)`` -> TUM-order ``(..., 4)`` (qx, qy, qz, qw) with qw >= 0 (Shepperd's method, vectorised).

    Of the four algebraically equal formulas the one with the largest pivot (4 w^2, 4 x^2, 4 y^2 or 4 z^2) is
    used, so the result is accurate for every rotation, angle pi included.
    """
    R = np.asarray(R, dtype=np.float64)
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    piv = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    cand = np.stack([
        np.stack([m21 - m12, m02 - m20, m10 - m01, piv[..., 0]], -1),
        np.stack([piv[..., 1], m01 + m10, m02 + m20, m21 - m12], -1),
        np.stack([m01 + m10, piv[..., 2], m12 + m21, m02 - m20], -1),
        np.stack([m02 + m20, m12 + m21, piv[..., 3], m10 - m01], -1),
    ], -2)  # (..., 4 candidates, 4), each = 4 * pivot_component * q
    k = np.argmax(piv, axis=-1)
    q = np.take_along_axis(cand, k[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


def xyzw_to_wxyz(quat_xyzw: np.ndarray) -> np.ndarray:
    """``(..., 4)`` (qx, qy, qz, qw) -> (qw, qx, qy, qz): the pose/TUM order to the Gaussian/PLY order."""
    return np.asarray(quat_xyzw)[..., [3, 0, 1, 2]]


def wxyz_to_xyzw(quat_wxyz: np.ndarray) -> np.ndarray:
    """``(..., 4)`` (qw, qx, qy, qz) -> (qx, qy, qz, qw): the Gaussian/PLY order to the pose/TUM order."""
    return np.asarray(quat_wxyz)[..., [1, 2, 3, 0]]


def quat_wxyz_to_rot(quat_wxyz: np.ndarray) -> np.ndarray:
    """Gaussian-order quaternion ``(..., 4)`` = (qw, qx, qy, qz) -> ``(..., 3, 3)`` (normalised, as
    :func:`quat_to_rot`); column j is the Gaussian's local axis j in the world."""
    return quat_to_rot(wxyz_to_xyzw(quat_wxyz))


def rot_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` -> Gaussian-order ``(..., 4)`` (qw, qx, qy, qz), qw >= 0."""
    return xyzw_to_wxyz(rot_to_quat(R))


def quat_wxyz_from_z_axis(n: np.ndarray) -> np.ndarray:
    """Unit vectors ``(..., 3)`` (not -z) -> the shortest-arc rotations ``(..., 4)`` wxyz taking the local z axis onto
    them (a disc's orientation from its normal): ``(1 + n_z, -n_y, n_x, 0)`` normalised."""
    n = np.asarray(n, dtype=np.float64)
    q = np.stack([1.0 + n[..., 2], -n[..., 1], n[..., 0], np.zeros(n.shape[:-1])], -1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Rotation ``(3, 3)`` and translation ``(3,)`` -> 4x4; batched ``(..., 3, 3)``, ``(..., 3)`` -> ``(..., 4, 4)``."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if R.ndim == 2:
        t = t.reshape(3)
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(batch + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def compose(*Ts: np.ndarray) -> np.ndarray:
    """``T1 @ T2 @ ...`` for ``(..., 4, 4)`` transforms (broadcasting)."""
    out = np.asarray(Ts[0], dtype=np.float64)
    for T in Ts[1:]:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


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
    """Apply ``(4, 4)`` to points ``(..., 3)``; or batched ``(..., 4, 4)`` to ``(..., N, 3)`` (one cloud per pose)."""
    T = np.asarray(T, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    if T.ndim == 2:
        return p @ T[:3, :3].T + T[:3, 3]
    return p @ np.swapaxes(T[..., :3, :3], -1, -2) + T[..., None, :3, 3]


def _left_jacobian(phi: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3) ``(..., 3)`` -> ``(..., 3, 3)``: ``I + B K + C K^2``."""
    phi = np.asarray(phi, dtype=np.float64)
    _, B, C, _ = _coeffs(np.sum(phi * phi, axis=-1))
    K = hat(phi)
    return np.eye(3) + B[..., None, None] * K + C[..., None, None] * (K @ K)


def _left_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """Closed-form inverse of :func:`_left_jacobian`: ``I - K / 2 + D K^2`` (angles up to pi)."""
    phi = np.asarray(phi, dtype=np.float64)
    _, _, _, D = _coeffs(np.sum(phi * phi, axis=-1))
    K = hat(phi)
    return np.eye(3) - 0.5 * K + D[..., None, None] * (K @ K)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Tangent ``(..., 6)`` = (rho, phi) -> ``(..., 4, 4)``. ``T = [[exp(phi), J(phi) rho], [0, 1]]``."""
    xi = np.asarray(xi, dtype=np.float64)
    if xi.shape[-1:] != (6,):
        if xi.size != 6:
            raise PoseError(f"tangent vector has shape {xi.shape}", "se3_exp", "(..., 6) = (rho, phi)")
        xi = xi.reshape(6)
    rho, phi = xi[..., :3], xi[..., 3:]
    t = (_left_jacobian(phi) @ rho[..., None])[..., 0]
    return make_pose(so3_exp(phi), t)


def se3_log(T: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` -> tangent ``(..., 6)`` = (rho, phi), rotation angle in [0, pi]."""
    T = np.asarray(T, dtype=np.float64)
    phi = so3_log(T[..., :3, :3])
    rho = (_left_jacobian_inv(phi) @ T[..., :3, 3, None])[..., 0]
    return np.concatenate([rho, phi], axis=-1)


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle (radians, [0, pi]) of rotation(s) ``(..., 3, 3)``; accurate for tiny angles too (atan2 form)."""
    R = np.asarray(R, dtype=np.float64)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    s = np.linalg.norm(vee(R - np.swapaxes(R, -1, -2)), axis=-1) / 2.0
    return np.arctan2(s, c)


def pose_error(T_est: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    """(translation error in metres, rotation error in radians) between two poses."""
    T_est = np.asarray(T_est, dtype=np.float64)
    T_ref = np.asarray(T_ref, dtype=np.float64)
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
    """4x4 -> ``(7,)`` ``tx ty tz qx qy qz qw`` (batched: ``(..., 4, 4)`` -> ``(..., 7)``)."""
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([T[..., :3, 3], rot_to_quat(T[..., :3, :3])], axis=-1)


def interpolate(T0: np.ndarray, T1: np.ndarray, s) -> np.ndarray:
    """Pose at fraction ``s`` from ``T0`` to ``T1``: slerp on rotation, linear on translation.

    ``R(s) = R0 exp(s log(R0^T R1))`` (the shorter arc; for a relative angle of exactly pi the arc is one of the
    two), ``t(s) = (1 - s) t0 + s t1``; ``s = 0`` gives ``T0``, ``s = 1`` gives ``T1``, values outside [0, 1]
    extrapolate. Broadcasts: ``T0, T1 (..., 4, 4)``, ``s`` scalar or ``(...)``.
    This is the decoupled (R3 x SO(3)) interpolation used for trajectories, not the SE(3) screw motion.
    """
    T0 = np.asarray(T0, dtype=np.float64)
    T1 = np.asarray(T1, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)[..., None]
    R0 = T0[..., :3, :3]
    dR = np.swapaxes(R0, -1, -2) @ T1[..., :3, :3]
    R = R0 @ so3_exp(s * so3_log(dR))
    t = (1.0 - s) * T0[..., :3, 3] + s * T1[..., :3, 3]
    return make_pose(R, t)


def interpolate_trajectory(times, poses, query_times, max_gap: float | None = None
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Poses at ``query_times (M,)`` from a trajectory ``times (N,)``, ``poses (N, 4, 4)`` (timestamp association).

    Each query is interpolated (:func:`interpolate`) between the two samples around it; a query equal to a sample
    time returns that sample. A query is invalid when it lies outside ``[times.min(), times.max()]`` or, with
    ``max_gap`` (seconds), when the samples around it are more than ``max_gap`` apart. Unsorted input is sorted.

    Returns ``(poses (M, 4, 4), valid (M,) bool)``; invalid rows are NaN. Raises :class:`PoseError` for mismatched
    lengths, repeated or non-finite timestamps, or an empty trajectory.
    """
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    P = np.asarray(poses, dtype=np.float64)
    q = np.asarray(query_times, dtype=np.float64).reshape(-1)
    if P.ndim != 3 or P.shape[1:] != (4, 4) or len(P) != len(t):
        raise PoseError(f"{len(t)} timestamps and poses of shape {P.shape}", "interpolate_trajectory",
                        "one 4x4 pose per timestamp")
    if len(t) == 0:
        raise PoseError("trajectory is empty", "interpolate_trajectory", "at least one pose")
    if not np.all(np.isfinite(t)):
        raise PoseError("trajectory timestamps are not finite", "interpolate_trajectory", "finite timestamps")
    order = np.argsort(t, kind="stable")
    t, P = t[order], P[order]
    if np.any(np.diff(t) <= 0):
        raise PoseError("trajectory has repeated timestamps", "interpolate_trajectory",
                        "strictly increasing timestamps")
    out = np.full((len(q), 4, 4), np.nan)
    valid = np.isfinite(q) & (q >= t[0]) & (q <= t[-1])
    if len(t) == 1:
        out[valid] = P[0]
        return out, valid
    i = np.clip(np.searchsorted(t, q, side="right") - 1, 0, len(t) - 2)
    gap = t[i + 1] - t[i]
    if max_gap is not None:
        exact = np.isclose(q, t[i], rtol=0.0, atol=0.0) | np.isclose(q, t[i + 1], rtol=0.0, atol=0.0)
        valid &= (gap <= max_gap) | exact
    if np.any(valid):
        iv = i[valid]
        s = (q[valid] - t[iv]) / gap[valid]
        out[valid] = interpolate(P[iv], P[iv + 1], s)
    return out, valid


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_world_cam`` (OpenCV camera axes) of a camera at ``eye`` looking at ``target``, image "up" towards ``up``
    (roll 0 in a z-up world). ``target - eye`` must not be parallel to ``up``."""
    eye = np.asarray(eye, dtype=np.float64)
    fwd = np.asarray(target, dtype=np.float64) - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, np.asarray(up, dtype=np.float64))
    n = np.linalg.norm(right)
    if n < 1e-9:
        raise PoseError("view direction is parallel to the up vector", "look_at", "a target not straight above/below")
    right /= n
    return make_pose(np.stack([right, np.cross(fwd, right), fwd], 1), eye)

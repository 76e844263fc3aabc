"""SE(3) / SO(3) in torch: batched, differentiable, float32 and float64 (same conventions as :mod:`.se3`).

Import it explicitly (``from iglnav_geo.geometry import se3_torch``): ``iglnav_geo.geometry`` does not pull torch in.

Shapes: axis-angle ``(..., 3)``, tangent ``(..., 6)`` = ``(rho, phi)`` (translation first, as in :mod:`.se3`),
rotations ``(..., 3, 3)``, poses ``(..., 4, 4)``, quaternions ``(..., 4)`` in TUM order ``(qx, qy, qz, qw)``
(``quat_xyzw``) except where a name says ``wxyz`` (the Gaussians' order: ``quat_wxyz_to_rot``, ``rot_to_quat_wxyz``).
Leading axes broadcast. Every function keeps the input dtype and device.

Numerics: the series coefficients switch to Taylor expansions near angle 0, and unused ``torch.where`` branches
are fed safe values, so values *and gradients* are finite at exactly zero angle. ``so3_log`` goes through a
Shepperd quaternion (largest pivot), accurate up to and including angle pi (where the log itself is
non-differentiable because of the +-axis ambiguity).

Pose gradients live in the right-perturbation tangent space (the renderer perturbs every pose with :func:`perturb`,
in :func:`iglnav_geo.render.project.world_to_cam`; the refiners step with its numpy twin)::

    T(xi) = perturb(T0, xi) = T0 @ se3_exp(xi),    xi = (rho, phi) in R^6, evaluated at xi = 0

i.e. ``xi`` is a small motion expressed in the *camera* frame of ``T0 = T_world_cam``: ``phi`` rotates the camera
about its own axes, ``rho`` moves it along its own x (right), y (down), z (forward). The update after a step is
``T0 <- perturb(T0, xi)``. The numpy twin is ``se3.se3_exp`` with the same ordering.
"""
from __future__ import annotations

import torch

Tensor = torch.Tensor

_SMALL_AB = 1e-6  # theta^2 below this: Taylor for sin(t)/t, (1-cos t)/t^2
_SMALL_CD = 1e-2  # theta^2 below this: Taylor for (t-sin t)/t^3 and the V^-1 coefficient


def _as_float(x, like: Tensor | None = None) -> Tensor:
    if isinstance(x, Tensor):
        return x if x.is_floating_point() else x.to(torch.get_default_dtype())
    if like is not None:
        return torch.as_tensor(x, dtype=like.dtype, device=like.device)
    return torch.as_tensor(x, dtype=torch.get_default_dtype())


def hat(w: Tensor) -> Tensor:
    """``(..., 3)`` -> ``(..., 3, 3)`` skew-symmetric, ``hat(w) @ v == cross(w, v)``."""
    w = _as_float(w)
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([torch.stack([o, -z, y], -1), torch.stack([z, o, -x], -1), torch.stack([-y, x, o], -1)], -2)


def vee(W: Tensor) -> Tensor:
    """``(..., 3, 3)`` -> ``(..., 3)`` (inverse of :func:`hat`)."""
    return torch.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)


def _coeffs(t2: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``A = sin t/t``, ``B = (1-cos t)/t^2``, ``C = (t-sin t)/t^3``, ``D = 1/t^2 - cot(t/2)/(2t)`` from ``t2 = t^2``.

    The exact branches get a safe argument where the Taylor branch is selected, so no NaN reaches the gradient.
    """
    small_ab = t2 < _SMALL_AB
    small_cd = t2 < _SMALL_CD
    t = torch.sqrt(torch.where(small_ab, torch.ones_like(t2), t2))
    A = torch.where(small_ab, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, torch.sin(t) / t)
    h = torch.sin(t / 2.0) / (t / 2.0)
    B = torch.where(small_ab, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 0.5 * h * h)
    tc = torch.sqrt(torch.where(small_cd, torch.ones_like(t2), t2))
    C = torch.where(small_cd, 1.0 / 6.0 - t2 / 120.0 + t2 ** 2 / 5040.0 - t2 ** 3 / 362880.0,
                    (tc - torch.sin(tc)) / tc ** 3)
    D = torch.where(small_cd, 1.0 / 12.0 + t2 / 720.0 + t2 ** 2 / 30240.0 + t2 ** 3 / 1209600.0,
                    1.0 / tc ** 2 - torch.cos(tc / 2.0) / (2.0 * tc * torch.sin(tc / 2.0)))
    return A, B, C, D


def _eye(n: int, like: Tensor) -> Tensor:
    return torch.eye(n, dtype=like.dtype, device=like.device)


# ---------------------------------------------------------------------------------------------------- SO(3)
def so3_exp(phi: Tensor) -> Tensor:
    """Rodrigues: axis-angle ``(..., 3)`` -> rotation ``(..., 3, 3)``."""
    phi = _as_float(phi)
    A, B, _, _ = _coeffs((phi * phi).sum(-1))
    K = hat(phi)
    return _eye(3, phi) + A[..., None, None] * K + B[..., None, None] * (K @ K)


def rot_to_quat(R: Tensor) -> Tensor:
    """Rotation ``(..., 3, 3)`` -> unit quaternion ``(..., 4)`` TUM order, ``qw >= 0`` (Shepperd, largest pivot)."""
    R = _as_float(R)
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    piv = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    cand = torch.stack([
        torch.stack([m21 - m12, m02 - m20, m10 - m01, piv[..., 0]], -1),
        torch.stack([piv[..., 1], m01 + m10, m02 + m20, m21 - m12], -1),
        torch.stack([m01 + m10, piv[..., 2], m12 + m21, m02 - m20], -1),
        torch.stack([m02 + m20, m12 + m21, piv[..., 3], m10 - m01], -1),
    ], -2)  # (..., 4, 4): candidate k = 4 q_k q; the largest pivot (>= 1 for a rotation) is well conditioned
    k = piv.argmax(-1)
    idx = k[..., None, None].expand(*k.shape, 1, 4)
    q = torch.gather(cand, -2, idx).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., 3:4] < 0, -q, q)


def quat_to_rot(quat_xyzw: Tensor) -> Tensor:
    """Quaternion ``(..., 4)`` TUM order (normalised here) -> rotation ``(..., 3, 3)``."""
    q = _as_float(quat_xyzw)
    x, y, z, w = (q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)).unbind(-1)
    return _unit_quat_rot(x, y, z, w)


def quat_wxyz_to_rot(quat_wxyz: Tensor) -> Tensor:
    """Gaussian-order quaternion ``(..., 4)`` = (qw, qx, qy, qz) (any norm) -> rotation ``(..., 3, 3)``."""
    q = _as_float(quat_wxyz)
    w, x, y, z = (q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)).unbind(-1)
    return _unit_quat_rot(x, y, z, w)


def rot_to_quat_wxyz(R: Tensor) -> Tensor:
    """Rotation ``(..., 3, 3)`` -> Gaussian-order unit quaternion ``(..., 4)`` (qw, qx, qy, qz), ``qw >= 0``."""
    return rot_to_quat(R)[..., [3, 0, 1, 2]]


def quat_wxyz_from_z_axis(n: Tensor) -> Tensor:
    """Unit vectors ``(..., 3)`` (not -z) -> shortest-arc rotations ``(..., 4)`` wxyz taking local z onto them
    (as :func:`.se3.quat_wxyz_from_z_axis`)."""
    q = torch.stack([1 + n[..., 2], -n[..., 1], n[..., 0], torch.zeros_like(n[..., 0])], -1)
    return q * torch.rsqrt((q * q).sum(-1, keepdim=True))


def quat_wxyz_mul(a_wxyz: Tensor, b_wxyz: Tensor) -> Tensor:
    """Hamilton product ``a b`` of ``(..., 4)`` wxyz quaternions (the rotation ``R(a) R(b)``)."""
    aw, ax, ay, az = a_wxyz.unbind(-1)
    bw, bx, by, bz = b_wxyz.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def _unit_quat_rot(x: Tensor, y: Tensor, z: Tensor, w: Tensor) -> Tensor:
    return torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        torch.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        torch.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def quat_to_rotvec(quat_xyzw: Tensor) -> Tensor:
    """Quaternion ``(..., 4)`` TUM order -> axis-angle ``(..., 3)``, angle in [0, pi]."""
    q = _as_float(quat_xyzw)
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[..., 3:4] < 0, -q, q)
    v, w = q[..., :3], q[..., 3]
    s2 = (v * v).sum(-1)
    small = s2 < 1e-8  # |v| < 1e-4: 2 atan(s/w)/s = (2/w)(1 - s^2/(3 w^2)) + O(s^4)
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    w_safe = torch.where(small, w, torch.ones_like(w))  # w ~ 1 wherever small is selected
    scale = torch.where(small, 2.0 / w_safe * (1.0 - s2 / (3.0 * w_safe * w_safe)), 2.0 * torch.atan2(s, w) / s)
    return v * scale[..., None]


def rotvec_to_quat(phi: Tensor) -> Tensor:
    """Axis-angle ``(..., 3)`` -> quaternion ``(..., 4)`` TUM order."""
    phi = _as_float(phi)
    t2 = (phi * phi).sum(-1)
    small = t2 < _SMALL_AB
    t = torch.sqrt(torch.where(small, torch.ones_like(t2), t2))
    k = torch.where(small, 0.5 - t2 / 48.0, torch.sin(t / 2.0) / t)
    c = torch.where(small, 1.0 - t2 / 8.0, torch.cos(t / 2.0))
    return torch.cat([phi * k[..., None], c[..., None]], -1)


def so3_log(R: Tensor) -> Tensor:
    """Rotation ``(..., 3, 3)`` -> axis-angle ``(..., 3)``, angle in [0, pi]; stable near 0 and pi."""
    return quat_to_rotvec(rot_to_quat(R))


def rotation_angle(R: Tensor) -> Tensor:
    """Angle ``(...)`` in [0, pi] of rotations ``(..., 3, 3)`` (atan2 form: accurate for tiny angles)."""
    c = (R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0
    s = vee(R - R.transpose(-1, -2)).norm(dim=-1) / 2.0
    return torch.atan2(s, c)


# ---------------------------------------------------------------------------------------------------- SE(3)
def make_pose(R: Tensor, t: Tensor) -> Tensor:
    """``R (..., 3, 3)``, ``t (..., 3)`` -> ``(..., 4, 4)`` (broadcasting)."""
    R = _as_float(R)
    t = _as_float(t, R)
    batch = torch.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    top = torch.cat([R.expand(*batch, 3, 3), t.expand(*batch, 3)[..., None]], -1)
    bottom = torch.zeros(*batch, 1, 4, dtype=R.dtype, device=R.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], -2)


def se3_exp(xi: Tensor) -> Tensor:
    """Tangent ``(..., 6)`` = (rho, phi) -> pose ``(..., 4, 4)`` = ``[[exp(phi), J(phi) rho], [0, 1]]``."""
    xi = _as_float(xi)
    rho, phi = xi[..., :3], xi[..., 3:]
    A, B, C, _ = _coeffs((phi * phi).sum(-1))
    K = hat(phi)
    K2 = K @ K
    eye = _eye(3, xi)
    R = eye + A[..., None, None] * K + B[..., None, None] * K2
    V = eye + B[..., None, None] * K + C[..., None, None] * K2
    return make_pose(R, (V @ rho[..., None])[..., 0])


def se3_log(T: Tensor) -> Tensor:
    """Pose ``(..., 4, 4)`` -> tangent ``(..., 6)`` = (rho, phi), rotation angle in [0, pi]."""
    T = _as_float(T)
    phi = so3_log(T[..., :3, :3])
    _, _, _, D = _coeffs((phi * phi).sum(-1))
    K = hat(phi)
    Vinv = _eye(3, T) - 0.5 * K + D[..., None, None] * (K @ K)
    rho = (Vinv @ T[..., :3, 3:4])[..., 0]
    return torch.cat([rho, phi], -1)


def compose(*Ts: Tensor) -> Tensor:
    """``T1 @ T2 @ ...`` for ``(..., 4, 4)`` (broadcasting)."""
    out = _as_float(Ts[0])
    for T in Ts[1:]:
        out = out @ _as_float(T, out)
    return out


def inverse(T: Tensor) -> Tensor:
    """Inverse of rigid transforms ``(..., 4, 4)``: ``[[R^T, -R^T t], [0, 1]]``."""
    T = _as_float(T)
    Rt = T[..., :3, :3].transpose(-1, -2)
    return make_pose(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def transform_points(T: Tensor, p: Tensor) -> Tensor:
    """``T (..., 4, 4)`` applied to points ``p (..., N, 3)`` -> ``(..., N, 3)``; ``p @ R^T + t``.

    The points need their own axis N (a single point is ``(1, 3)``); batch axes of T and p broadcast.
    """
    T = _as_float(T)
    p = _as_float(p, T)
    return p @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]


def perturb(T: Tensor, xi: Tensor) -> Tensor:
    """Right perturbation ``T @ se3_exp(xi)``: ``T (..., 4, 4)``, ``xi (..., 6)`` = (rho, phi) in T's own frame.

    The renderer's and the refiners' pose gradients are taken w.r.t. this ``xi`` at ``xi = 0``.
    """
    T = _as_float(T)
    return T @ se3_exp(_as_float(xi, T))


def interpolate(T0: Tensor, T1: Tensor, s) -> Tensor:
    """Slerp on rotation, linear on translation (as :func:`.se3.interpolate`): ``T0, T1 (..., 4, 4)``,
    ``s`` scalar or ``(...)``."""
    T0 = _as_float(T0)
    T1 = _as_float(T1, T0)
    s = _as_float(s, T0)[..., None]
    R0 = T0[..., :3, :3]
    R = R0 @ so3_exp(s * so3_log(R0.transpose(-1, -2) @ T1[..., :3, :3]))
    t = (1.0 - s) * T0[..., :3, 3] + s * T1[..., :3, 3]
    return make_pose(R, t)


# ---------------------------------------------------------------------------------------------------- camera model
def rotation_from_pitch_yaw(pitch, yaw) -> Tensor:
    """Roll-free ``R_world_cam (..., 3, 3)`` (torch twin of :func:`.icosphere.rotation_from_pitch_yaw`).

    Columns x_cam = (sin y, -cos y, 0), y_cam = (sin p cos y, sin p sin y, -cos p), z_cam = direction.
    """
    p = _as_float(pitch)
    y = _as_float(yaw, p)
    p, y = torch.broadcast_tensors(p, y)
    cp, sp, cy, sy = torch.cos(p), torch.sin(p), torch.cos(y), torch.sin(y)
    x = torch.stack([sy, -cy, torch.zeros_like(p)], -1)
    yv = torch.stack([sp * cy, sp * sy, -cp], -1)
    z = torch.stack([cp * cy, cp * sy, sp], -1)
    return torch.stack([x, yv, z], -1)


__all__ = ["hat", "vee", "so3_exp", "so3_log", "rot_to_quat", "quat_to_rot", "quat_to_rotvec", "rotvec_to_quat",
           "quat_wxyz_to_rot", "rot_to_quat_wxyz", "quat_wxyz_mul", "quat_wxyz_from_z_axis",
           "rotation_angle", "make_pose", "se3_exp", "se3_log", "compose", "inverse", "transform_points", "perturb",
           "interpolate", "rotation_from_pitch_yaw"]

"""torch SE(3)/SO(3) against the numpy reference, in float64 and float32, plus gradients (gradcheck, float64)."""
from __future__ import annotations

import math

import numpy as np
import pytest

import torch
from torch.autograd import gradcheck  # noqa: E402

from iglnav_geo.geometry import icosphere as ico  # noqa: E402
from iglnav_geo.geometry import se3  # noqa: E402
from iglnav_geo.geometry import se3_torch as st  # noqa: E402

F64 = torch.float64
TOL = {torch.float64: dict(atol=1e-12, rtol=1e-12), torch.float32: dict(atol=2e-5, rtol=2e-5)}


def _rotvecs(rng, n):
    """Axis-angle samples spanning all angles, with tiny ones and ones close to pi."""
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    special = [0.0, 1e-12, 1e-7, 1e-4, 0.0999, 0.1001, math.pi - 1e-4, math.pi - 1e-6]
    if n <= len(special):
        return axis * rng.uniform(0, math.pi - 1e-3, n)[:, None]
    angle = np.concatenate([rng.uniform(0, math.pi - 1e-3, n - len(special)), special])
    return axis * angle[:, None]


def _tangents(rng, n):
    return np.concatenate([rng.normal(size=(n, 3)) * 2, _rotvecs(rng, n)], axis=1)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_matches_numpy(rng, dtype):
    xi = _tangents(rng, 64)
    x = torch.tensor(xi, dtype=dtype)
    T = st.se3_exp(x)
    assert T.dtype == dtype and T.shape == (64, 4, 4)
    Tn = se3.se3_exp(xi)
    np.testing.assert_allclose(T.double().numpy(), Tn, **TOL[dtype])
    np.testing.assert_allclose(st.so3_exp(x[:, 3:]).double().numpy(), se3.so3_exp(xi[:, 3:]), **TOL[dtype])
    # logs of float-rounded inputs: compare against numpy's log of the very same matrices
    Tin = torch.tensor(Tn, dtype=dtype)
    Tin64 = Tin.double().numpy()
    tol = TOL[dtype] if dtype == F64 else dict(atol=2e-4, rtol=1e-4)  # float32 log near pi is ~sqrt(eps)-limited
    np.testing.assert_allclose(st.se3_log(Tin).double().numpy(), se3.se3_log(Tin64), **tol)
    np.testing.assert_allclose(st.so3_log(Tin[:, :3, :3]).double().numpy(), se3.so3_log(Tin64[:, :3, :3]), **tol)
    np.testing.assert_allclose(st.inverse(Tin).double().numpy(), se3.inverse(Tin64), **TOL[dtype])
    q = st.rot_to_quat(Tin[:, :3, :3])
    np.testing.assert_allclose(q.double().numpy(), se3.rot_to_quat(Tin64[:, :3, :3]), **tol)
    np.testing.assert_allclose(st.quat_to_rot(q).double().numpy(), se3.quat_to_rot(q.double().numpy()),
                               **TOL[dtype])
    np.testing.assert_allclose(st.rotation_angle(Tin[:, :3, :3]).double().numpy(),
                               se3.rotation_angle(Tin64[:, :3, :3]), **tol)
    p = rng.normal(size=(64, 7, 3))
    np.testing.assert_allclose(st.transform_points(Tin, torch.tensor(p, dtype=dtype)).double().numpy(),
                               se3.transform_points(Tin64, p), **TOL[dtype])


def test_float32_small_angles_are_accurate():
    """float32 near zero: relative accuracy, no cancellation (the exact formulas would lose all digits here)."""
    for angle in (1e-7, 1e-5, 1e-3, 0.05, 0.2):
        xi = np.array([0.5, -1.0, 2.0, 0.6 * angle, -0.8 * angle, 0.0])
        T32 = st.se3_exp(torch.tensor(xi, dtype=torch.float32))
        T64 = se3.se3_exp(xi)
        np.testing.assert_allclose(T32.double().numpy(), T64, atol=3e-7)
        back = st.se3_log(torch.tensor(T64, dtype=torch.float32)).double().numpy()
        np.testing.assert_allclose(back[3:], xi[3:], rtol=1e-3, atol=1e-7)


def test_near_pi_float32():
    for axis in ([1.0, 0, 0], [0, 1.0, 1.0], [1.0, -2.0, 0.5]):
        a = np.asarray(axis) / np.linalg.norm(axis)
        R = torch.tensor(se3.so3_exp(a * (math.pi - 1e-4)), dtype=torch.float32)
        phi = st.so3_log(R).double().numpy()
        assert abs(np.linalg.norm(phi) - (math.pi - 1e-4)) < 1e-3
        assert abs(abs(np.dot(phi / np.linalg.norm(phi), a)) - 1) < 1e-5
        np.testing.assert_allclose(st.so3_exp(torch.tensor(phi, dtype=torch.float32)).numpy(), R.numpy(), atol=1e-5)


def test_broadcasting_quaternions_and_interpolate(rng):
    T0 = torch.tensor(se3.se3_exp(_tangents(rng, 5)))
    T1 = torch.tensor(se3.se3_exp(_tangents(rng, 5)))
    s = torch.tensor([0.0, 0.3, 0.5, 1.0, 0.7], dtype=F64)
    Ti = st.interpolate(T0, T1, s)
    for k in range(5):
        np.testing.assert_allclose(Ti[k].numpy(), se3.interpolate(T0[k].numpy(), T1[k].numpy(), float(s[k])),
                                   atol=1e-10)
    assert st.compose(T0[:, None], T1[None]).shape == (5, 5, 4, 4)
    np.testing.assert_allclose(st.compose(T0, T1).numpy(), se3.compose(T0.numpy(), T1.numpy()), atol=1e-12)
    # quaternion round trip with sign ambiguity
    q = torch.tensor(rng.normal(size=(3, 4, 4)))
    q = q / q.norm(dim=-1, keepdim=True)
    q2 = st.rot_to_quat(st.quat_to_rot(q))
    sign = torch.sign((q * q2).sum(-1, keepdim=True))
    torch.testing.assert_close(q2 * sign, q)
    torch.testing.assert_close(st.quat_to_rotvec(q2), st.so3_log(st.quat_to_rot(q)))
    torch.testing.assert_close(st.rotvec_to_quat(st.quat_to_rotvec(q2)), q2)
    P = torch.tensor(rng.normal(size=(5, 10, 3)))
    torch.testing.assert_close(st.transform_points(st.inverse(T0), st.transform_points(T0, P)), P)
    torch.testing.assert_close(st.se3_exp(st.se3_log(T0)), T0)


def test_gradients_finite_at_zero():
    eye = torch.eye(4, dtype=F64)
    for f in (st.se3_exp, st.so3_exp, lambda x: st.se3_log(st.se3_exp(x)), lambda x: st.perturb(eye, x)):
        x = torch.zeros(2, 6 if f is not st.so3_exp else 3, dtype=F64, requires_grad=True)
        (f(x) * torch.arange(1.0, 1 + f(x).numel(), dtype=F64).reshape(f(x).shape)).sum().backward()
        assert torch.isfinite(x.grad).all()
    R = torch.eye(3, dtype=F64, requires_grad=True)
    st.so3_log(R).sum().backward()
    assert torch.isfinite(R.grad).all()


@pytest.mark.parametrize("scale", [1.0, 1e-5, "pi"])
def test_gradcheck(rng, scale):
    xi = _tangents(rng, 4)
    if scale == "pi":
        xi[:, 3:] *= (math.pi - 0.05) / np.linalg.norm(xi[:, 3:], axis=1, keepdims=True)
    else:
        xi[:, 3:] *= scale
    x = torch.tensor(xi, requires_grad=True)
    assert gradcheck(st.se3_exp, (x,))
    assert gradcheck(st.so3_exp, (x[:, 3:].detach().requires_grad_(),))
    assert gradcheck(lambda v: st.se3_log(st.se3_exp(v)), (x,))
    R = torch.tensor(se3.so3_exp(xi[:, 3:]), requires_grad=True)
    assert gradcheck(st.so3_log, (R,))
    assert gradcheck(st.rot_to_quat, (R,))
    T = torch.tensor(se3.se3_exp(xi), requires_grad=True)
    assert gradcheck(st.se3_log, (T,))
    assert gradcheck(st.inverse, (T,))
    q = torch.tensor(rng.normal(size=(4, 4)), requires_grad=True)
    assert gradcheck(st.quat_to_rot, (q,))
    p = torch.tensor(rng.normal(size=(4, 5, 3)), requires_grad=True)
    assert gradcheck(st.transform_points, (T, p))
    assert gradcheck(st.perturb, (T, x))
    T1 = torch.tensor(se3.se3_exp(_tangents(rng, 4)))
    s = torch.tensor([0.2, 0.5, 0.8, 0.4], dtype=F64, requires_grad=True)
    assert gradcheck(lambda a, b: st.interpolate(a, T1, b), (T, s))


def test_perturb_is_right_multiplication_in_camera_frame(rng):
    """d/dxi of the world point of a camera point p_c, at xi = 0: [R, -R hat(p_c)] (rho first, then phi)."""
    T0 = torch.tensor(se3.se3_exp(_tangents(rng, 1)[0]))
    p_c = torch.tensor([[0.3, -0.2, 2.0]], dtype=F64)
    J = torch.autograd.functional.jacobian(
        lambda xi: st.transform_points(st.perturb(T0, xi), p_c)[0], torch.zeros(6, dtype=F64))
    R = T0[:3, :3]
    torch.testing.assert_close(J[:, :3], R)
    torch.testing.assert_close(J[:, 3:], -R @ st.hat(p_c[0]))
    xi = torch.tensor([0.1, 0.0, 0.0, 0.0, 0.0, 0.0], dtype=F64)  # 10 cm along the camera's own x (right)
    moved = st.perturb(T0, xi)
    torch.testing.assert_close(moved[:3, 3] - T0[:3, 3], 0.1 * R[:, 0])
    torch.testing.assert_close(moved[:3, :3], R)


def test_rotation_from_pitch_yaw_torch(rng):
    p = rng.uniform(-1.5, 1.5, 20)
    y = rng.uniform(-math.pi, math.pi, 20)
    for dtype in (F64, torch.float32):
        R = st.rotation_from_pitch_yaw(torch.tensor(p, dtype=dtype), torch.tensor(y, dtype=dtype))
        assert R.dtype == dtype
        np.testing.assert_allclose(R.double().numpy(), ico.rotation_from_pitch_yaw(p, y), **TOL[dtype])
    pt = torch.tensor(p, requires_grad=True)
    yt = torch.tensor(y, requires_grad=True)
    assert gradcheck(st.rotation_from_pitch_yaw, (pt, yt))


def test_quaternion_orders_agree_in_numpy_torch_and_numba(rng):
    """One rotation, three implementations and two orders: ``quat_wxyz_to_rot`` (numpy, torch, numba) against the
    numpy xyzw ``quat_to_rot`` (held to scipy in test_geometry.py), for unnormalised inputs; the order converters
    and ``rot_to_quat_wxyz`` invert it."""
    from iglnav_geo.geometry import se3_numba

    q_xyzw = rng.normal(size=(200, 4)) * rng.uniform(0.1, 10.0, size=(200, 1))   # any norm
    q_wxyz = se3.xyzw_to_wxyz(q_xyzw)
    np.testing.assert_array_equal(se3.wxyz_to_xyzw(q_wxyz), q_xyzw)
    R = se3.quat_to_rot(q_xyzw)
    np.testing.assert_allclose(se3.quat_wxyz_to_rot(q_wxyz), R, atol=1e-14)
    np.testing.assert_allclose(st.quat_wxyz_to_rot(torch.as_tensor(q_wxyz)).numpy(), R, atol=1e-14)
    np.testing.assert_allclose(st.quat_to_rot(torch.as_tensor(q_xyzw)).numpy(), R, atol=1e-14)
    np.testing.assert_allclose(se3_numba.quat_wxyz_to_rot(q_wxyz), R, atol=1e-14)
    np.testing.assert_allclose(se3_numba.quat_wxyz_to_rot(q_wxyz.astype(np.float32)), R, atol=1e-6)
    # back to quaternions (unit, w >= 0): the same rotation, in the order the name says
    u = q_wxyz / np.linalg.norm(q_wxyz, axis=1, keepdims=True) * np.sign(q_wxyz[:, :1])
    np.testing.assert_allclose(se3.rot_to_quat_wxyz(R), u, atol=1e-12)
    np.testing.assert_allclose(st.rot_to_quat_wxyz(torch.as_tensor(R)).numpy(), u, atol=1e-12)
    # the Hamilton product composes rotations: R(a b) = R(a) R(b)
    a, b = torch.as_tensor(q_wxyz[:100]), torch.as_tensor(q_wxyz[100:])
    np.testing.assert_allclose(st.quat_wxyz_to_rot(st.quat_wxyz_mul(a, b)).numpy(),
                               (st.quat_wxyz_to_rot(a) @ st.quat_wxyz_to_rot(b)).numpy(), atol=1e-12)
    assert gradcheck(st.quat_wxyz_to_rot, (torch.as_tensor(q_wxyz[:5]).requires_grad_(),))


def test_disc_orientation_from_normal_numpy_and_torch(rng):
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n[n[:, 2] < 0] *= -1
    q = se3.quat_wxyz_from_z_axis(n)
    np.testing.assert_allclose(se3.quat_wxyz_to_rot(q)[:, :, 2], n, atol=1e-12)       # local z -> n
    np.testing.assert_allclose(st.quat_wxyz_from_z_axis(torch.as_tensor(n)).numpy(), q, atol=1e-12)

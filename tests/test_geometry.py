"""numpy SE(3)/SO(3), interpolation and Camera: known values, independent references, hypothesis properties."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iglnav_geo.errors import CameraError, PoseError
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera, focal_from_fov, fov_from_focal

SETTINGS = settings(max_examples=100, deadline=None)

# ---------------------------------------------------------------------------------------------------- strategies
unit_f = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
axis_st = st.tuples(unit_f, unit_f, unit_f).filter(lambda v: np.linalg.norm(v) > 1e-3) \
    .map(lambda v: np.asarray(v) / np.linalg.norm(v))


@st.composite
def rotvec_st(draw, max_angle=math.pi - 1e-6):
    """Axis-angle with angle in [0, max_angle], with extra weight on angles near 0 and near pi."""
    axis = draw(axis_st)
    angle = draw(st.one_of(st.floats(0.0, max_angle), st.floats(0.0, 1e-6), st.floats(max_angle - 1e-4, max_angle)))
    return axis * angle


@st.composite
def tangent_st(draw, max_angle=math.pi - 1e-6):
    rho = np.array(draw(st.tuples(*[st.floats(-10.0, 10.0)] * 3)))
    return np.concatenate([rho, draw(rotvec_st(max_angle))])


@st.composite
def quat_st(draw):
    q = np.array(draw(st.tuples(unit_f, unit_f, unit_f, unit_f)))
    if np.linalg.norm(q) < 1e-3:
        q = np.array([0.0, 0.0, 0.0, 1.0])
    return q / np.linalg.norm(q)


def twist_matrix(xi):
    X = np.zeros((4, 4))
    X[:3, :3] = se3.hat(xi[3:])
    X[:3, 3] = xi[:3]
    return X


def random_poses(rng, n):
    xi = np.concatenate([rng.normal(size=(n, 3)), rng.uniform(-1, 1, (n, 3)) * 1.7], axis=1)
    return se3.se3_exp(xi)


# ---------------------------------------------------------------------------------------------------- SO(3) / SE(3)
def test_hat_vee_and_cross(rng):
    w, v = rng.normal(size=(2, 5, 3))
    np.testing.assert_allclose((se3.hat(w) @ v[..., None])[..., 0], np.cross(w, v), atol=1e-12)
    np.testing.assert_allclose(se3.vee(se3.hat(w)), w)


def test_se3_exp_matches_matrix_exponential(rng):
    """Independent reference: scipy's expm of the 4x4 twist [[hat(phi), rho], [0, 0]] (tangent order rho, phi)."""
    from scipy.linalg import expm

    for xi in rng.normal(size=(20, 6)) * [1, 1, 1, 1.2, 1.2, 1.2]:
        np.testing.assert_allclose(se3.se3_exp(xi), expm(twist_matrix(xi)), atol=1e-12)


def test_known_values():
    R = se3.so3_exp([0, 0, math.pi / 2])
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    T = se3.se3_exp([1, 2, 3, 0, 0, 0])
    np.testing.assert_allclose(T, se3.make_pose(np.eye(3), [1, 2, 3]))
    np.testing.assert_allclose(se3.rot_to_quat(R), [0, 0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-15)


def test_rot_to_quat_matches_scipy_and_is_vectorised(rng):
    from scipy.spatial.transform import Rotation

    R = Rotation.random(500, random_state=1)
    q = se3.rot_to_quat(R.as_matrix())
    ref = R.as_quat()  # scipy: scalar last, (x, y, z, w) = TUM order
    ref = np.where(ref[:, 3:] < 0, -ref, ref)
    np.testing.assert_allclose(q, ref, atol=1e-12)
    assert np.all(q[:, 3] >= 0)
    assert se3.rot_to_quat(R.as_matrix().reshape(5, 100, 3, 3)).shape == (5, 100, 4)


def test_rotations_at_pi_and_tiny_angles():
    for axis in np.eye(3).tolist() + [[1, 1, 0], [1, -2, 3], [0, -1, 1]]:
        a = np.asarray(axis, float) / np.linalg.norm(axis)
        for angle in (math.pi, math.pi - 1e-9, math.pi - 1e-5):
            R = se3.so3_exp(a * angle)
            phi = se3.so3_log(R)
            assert abs(np.linalg.norm(phi) - angle) < 1e-9
            np.testing.assert_allclose(se3.so3_exp(phi), R, atol=1e-12)
        for angle in (1e-13, 1e-9, 1e-6, 1e-4, 0.09, 0.11):
            phi = se3.so3_log(se3.so3_exp(a * angle))
            np.testing.assert_allclose(phi, a * angle, rtol=1e-7, atol=1e-18)
            assert abs(se3.rotation_angle(se3.so3_exp(a * angle)) - angle) < 1e-7 * angle


def test_batched_equals_loop(rng):
    xi = rng.normal(size=(4, 3, 6))
    T = se3.se3_exp(xi)
    assert T.shape == (4, 3, 4, 4)
    for i in range(4):
        for j in range(3):
            np.testing.assert_allclose(T[i, j], se3.se3_exp(xi[i, j]), atol=1e-14)
            np.testing.assert_allclose(se3.se3_log(T)[i, j], se3.se3_log(T[i, j]), atol=1e-14)
    p = rng.normal(size=(4, 3, 10, 3))
    out = se3.transform_points(T, p)
    np.testing.assert_allclose(out[2, 1], se3.transform_points(T[2, 1], p[2, 1]), atol=1e-14)
    assert se3.transform_points(T[0, 0], p[0, 0, 0]).shape == (3,)
    np.testing.assert_allclose(se3.compose(T[0, 0], T[1, 1], T[2, 2]), T[0, 0] @ T[1, 1] @ T[2, 2])


def test_se3_exp_rejects_wrong_shape():
    with pytest.raises(PoseError):
        se3.se3_exp(np.zeros(5))


def test_pose_error_and_tum_round_trip(rng):
    T = random_poses(rng, 1)[0]
    assert se3.pose_error(T, T) == (0.0, 0.0)
    dT = se3.make_pose(se3.so3_exp([0, 0.02, 0]), [0.3, 0, 0.4])
    te, re = se3.pose_error(T @ dT, T)
    assert abs(te - 0.5) < 1e-12 and abs(re - 0.02) < 1e-12
    np.testing.assert_allclose(se3.pose_from_tum(se3.pose_to_tum(T)), T, atol=1e-12)


@SETTINGS
@given(tangent_st(max_angle=2 * math.pi - 1e-3))
def test_prop_exp_log_exp(xi):
    T = se3.se3_exp(xi)
    np.testing.assert_allclose(se3.se3_exp(se3.se3_log(T)), T, atol=1e-9)


@SETTINGS
@given(tangent_st())
def test_prop_log_exp(xi):
    np.testing.assert_allclose(se3.se3_log(se3.se3_exp(xi)), xi, atol=1e-8 * (1 + np.abs(xi).max()))


@SETTINGS
@given(quat_st())
def test_prop_quaternion_round_trip(q):
    q2 = se3.rot_to_quat(se3.quat_to_rot(q))
    s = 1.0 if np.dot(q, q2) >= 0 else -1.0  # q and -q are the same rotation
    np.testing.assert_allclose(s * q2, q, atol=1e-10)
    assert q2[3] >= 0
    R = se3.quat_to_rot(q)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(R) - 1) < 1e-12
    np.testing.assert_allclose(se3.so3_exp(se3.quat_to_rotvec(q)), R, atol=1e-10)


@SETTINGS
@given(tangent_st(max_angle=2 * math.pi))
def test_prop_inverse(xi):
    T = se3.se3_exp(xi)
    np.testing.assert_allclose(se3.inverse(T) @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(T @ se3.inverse(T), np.eye(4), atol=1e-12)


def test_quat_to_rot_rejects_zero():
    with pytest.raises(PoseError):
        se3.quat_to_rot([0, 0, 0, 0])


# ---------------------------------------------------------------------------------------------------- interpolation
def test_interpolate_endpoints_and_constant_velocity(rng):
    T0 = random_poses(rng, 1)[0]
    w = np.array([0.2, -0.5, 0.9])  # body-frame angular velocity (total angle ~1.05 rad)
    T1 = se3.make_pose(T0[:3, :3] @ se3.so3_exp(w), T0[:3, 3] + [1.0, -2.0, 0.5])
    np.testing.assert_allclose(se3.interpolate(T0, T1, 0.0), T0, atol=1e-12)
    np.testing.assert_allclose(se3.interpolate(T0, T1, 1.0), T1, atol=1e-12)
    for s in (0.25, 0.5, 0.9, 1.5, -0.3):
        Ts = se3.interpolate(T0, T1, s)
        np.testing.assert_allclose(Ts[:3, :3], T0[:3, :3] @ se3.so3_exp(s * w), atol=1e-12)
        np.testing.assert_allclose(Ts[:3, 3], T0[:3, 3] + s * np.array([1.0, -2.0, 0.5]), atol=1e-12)
    s = np.array([0.0, 0.5, 1.0])
    Tb = se3.interpolate(np.broadcast_to(T0, (3, 4, 4)), np.broadcast_to(T1, (3, 4, 4)), s)
    np.testing.assert_allclose(Tb[1], se3.interpolate(T0, T1, 0.5), atol=1e-14)


def _constant_motion(t, T0, w, v):
    """Ground truth: rotation at constant body angular velocity w, translation at constant velocity v."""
    t = np.asarray(t, float)
    return se3.make_pose(T0[:3, :3] @ se3.so3_exp(t[:, None] * w), T0[:3, 3] + t[:, None] * v)


def test_interpolate_trajectory_recovers_constant_motion(rng):
    T0 = random_poses(rng, 1)[0]
    w, v = np.array([0.1, 0.4, -0.3]), np.array([0.5, 0.0, -0.2])
    times = np.sort(rng.uniform(0, 10, 40))
    times[0], times[-1] = 0.0, 10.0
    poses = _constant_motion(times, T0, w, v)
    q = np.concatenate([rng.uniform(0, 10, 100), times[[0, 5, 39]], [-0.1, 10.01, np.nan]])
    perm = rng.permutation(len(times))  # unsorted input is sorted internally
    out, valid = se3.interpolate_trajectory(times[perm], poses[perm], q)
    np.testing.assert_array_equal(valid, [True] * 103 + [False] * 3)
    np.testing.assert_allclose(out[:103], _constant_motion(q[:103], T0, w, v), atol=1e-10)
    np.testing.assert_allclose(out[100:103], poses[[0, 5, 39]], atol=1e-12)  # exact samples
    assert np.all(np.isnan(out[103:]))


def test_interpolate_trajectory_max_gap_and_errors(rng):
    times = np.array([0.0, 1.0, 1.1, 5.0])
    poses = random_poses(rng, 4)
    out, valid = se3.interpolate_trajectory(times, poses, [0.5, 1.05, 3.0, 5.0, 1.0], max_gap=0.5)
    np.testing.assert_array_equal(valid, [False, True, False, True, True])
    np.testing.assert_allclose(out[3], poses[3], atol=1e-12)
    np.testing.assert_allclose(out[4], poses[1], atol=1e-12)
    out, valid = se3.interpolate_trajectory([2.0], poses[:1], [2.0, 2.5])
    np.testing.assert_array_equal(valid, [True, False])
    with pytest.raises(PoseError):
        se3.interpolate_trajectory([0.0, 1.0, 1.0], poses[:3], [0.5])
    with pytest.raises(PoseError):
        se3.interpolate_trajectory([0.0, 1.0], poses[:3], [0.5])
    with pytest.raises(PoseError):
        se3.interpolate_trajectory([], np.zeros((0, 4, 4)), [0.5])


# ---------------------------------------------------------------------------------------------------- Camera
@st.composite
def camera_st(draw):
    w = draw(st.integers(8, 2000))
    h = draw(st.integers(8, 2000))
    hfov = draw(st.floats(0.2, 3.0))
    fx = focal_from_fov(w, hfov)
    fy = fx * draw(st.floats(0.8, 1.25))
    cx = draw(st.floats(0.2, 0.8)) * w
    cy = draw(st.floats(0.2, 0.8)) * h
    return Camera(w, h, fx, fy, cx, cy)


@SETTINGS
@given(camera_st(), st.floats(0, 1), st.floats(0, 1), st.floats(0.05, 100.0))
def test_prop_project_backproject(cam, fu, fv, z):
    uv = np.array([[fu * (cam.width - 1), fv * (cam.height - 1)]])
    p = cam.backproject(uv, np.array([z]))
    uv2, z2 = cam.project(p)
    np.testing.assert_allclose(uv2, uv, atol=1e-9 * max(cam.width, cam.height))
    np.testing.assert_allclose(z2, [z], rtol=1e-12)
    assert cam.in_image(uv2).all()
    np.testing.assert_allclose(cam.backproject(*cam.project(p)), p, rtol=1e-9, atol=1e-12)


@SETTINGS
@given(camera_st(), st.integers(8, 3000), st.integers(8, 3000))
def test_prop_resized_round_trip(cam, w2, h2):
    back = cam.resized(w2, h2).resized(cam.width, cam.height)
    np.testing.assert_allclose([back.fx, back.fy, back.cx, back.cy], [cam.fx, cam.fy, cam.cx, cam.cy],
                               rtol=1e-12, atol=1e-9)
    small = cam.resized(w2, h2)
    # the same ray lands on corresponding pixel positions (edges at -0.5 and W - 0.5 scale together)
    ray = np.array([[0.1, -0.05, 1.0]])
    uv, _ = cam.project(ray)
    uv2, _ = small.project(ray)
    np.testing.assert_allclose((uv2 + 0.5) / [w2, h2], (uv + 0.5) / [cam.width, cam.height], atol=1e-9)
    assert abs(small.hfov - fov_from_focal(w2, small.fx)) < 1e-12
    assert abs(small.hfov - cam.hfov) < 1e-12  # resizing keeps the field of view


@SETTINGS
@given(st.integers(2, 4000), st.floats(0.01, math.pi - 0.01))
def test_prop_hfov_focal(size, fov):
    f = focal_from_fov(size, fov)
    assert abs(fov_from_focal(size, f) - fov) < 1e-12
    cam = Camera.from_hfov(size, size // 2 + 1, fov)
    assert abs(cam.hfov - fov) < 1e-12 and cam.fx == cam.fy
    assert cam.cx == (size - 1) / 2


def test_camera_known_values_and_depth():
    cam = Camera.from_hfov(640, 480, math.radians(90))
    assert cam.fx == pytest.approx(320.0)
    d = np.full(cam.shape, 2.0, np.float32)
    d[0, 0] = 0.0
    P = cam.backproject_depth(d)
    assert P.shape == (480, 640, 3)
    np.testing.assert_allclose(P[240, 320], cam.backproject(np.array([320.0, 240.0]), 2.0))
    assert np.all(P[0, 0] == 0)
    np.testing.assert_allclose(P[0, -1], [2.0 * (639 - 319.5) / 320, 2.0 * (0 - 239.5) / 320, 2.0])
    with pytest.raises(CameraError):
        cam.backproject_depth(np.ones((10, 10)))
    assert cam.in_image(np.array([[-0.5, -0.5], [639.49, 479.49]])).all()
    assert not cam.in_image(np.array([[639.5, 0.0]])).any()


@pytest.mark.parametrize("kw", [dict(fx=0.0), dict(fx=-1.0), dict(fy=float("nan")), dict(width=0),
                                dict(height=-3), dict(width=10.5), dict(cx="a")])
def test_camera_rejects_bad_values(kw):
    base = dict(width=64, height=48, fx=50.0, fy=50.0, cx=32.0, cy=24.0)
    base.update(kw)
    with pytest.raises(CameraError):
        Camera(**base)


def test_camera_accepts_numpy_numbers():
    cam = Camera(np.int64(64), np.float32(48.0), np.float32(50), 50, 32, 24)
    assert (cam.width, cam.height) == (64, 48) and type(cam.height) is int and type(cam.fx) is float
    assert Camera.from_dict(cam.to_dict()) == cam


def test_look_at_is_level_and_points_at_the_target():
    from iglnav_geo.geometry.se3 import look_at

    T = look_at([1.0, 2.0, 1.5], [4.0, -1.0, 0.5])
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0
    d = np.array([3.0, -3.0, -1.0])
    np.testing.assert_allclose(R[:, 2], d / np.linalg.norm(d), atol=1e-12)  # optical axis at the target
    assert abs(R[2, 0]) < 1e-12 and R[2, 1] < 0  # camera x horizontal (roll 0), image down points down
    with pytest.raises(PoseError):
        look_at([0, 0, 0], [0, 0, 1])

"""Icosphere subdivision and the paper's camera-direction model (pitch, yaw, roll 0)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iglnav_geo.errors import PoseError
from iglnav_geo.geometry import icosphere as ico
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.geometry.icosphere import icosphere

SETTINGS = settings(max_examples=100, deadline=None)
LEVELS = [0, 1, 2, 3, 4]


# ---------------------------------------------------------------------------------------------------- icosphere
@pytest.mark.parametrize("level,n", zip(LEVELS, [12, 42, 162, 642, 2562]))
def test_counts_and_unit_norm(level, n):
    V, F = icosphere(level)
    assert V.shape == (n, 3) and V.dtype == np.float64 and n == ico.num_vertices(level)
    assert F.shape == (20 * 4 ** level, 3) and np.issubdtype(F.dtype, np.integer)
    E = ico.icosphere_edges(level)
    assert len(E) == 30 * 4 ** level and len(V) - len(E) + len(F) == 2  # Euler: a closed genus-0 surface
    np.testing.assert_allclose(np.linalg.norm(V, axis=1), 1.0, atol=1e-15)
    assert len(np.unique(np.round(V, 12), axis=0)) == n  # no duplicated vertices
    assert F.min() == 0 and F.max() == n - 1 and len(np.unique(F)) == n


@pytest.mark.parametrize("level", LEVELS)
def test_faces_oriented_outward_and_consistent(level):
    V, F = icosphere(level)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n = np.cross(b - a, c - a)
    assert np.all(np.einsum("ij,ij->i", n, a + b + c) > 0)
    # consistent orientation: every directed edge appears exactly once, and its reverse exactly once
    directed = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    keys = directed[:, 0] * len(V) + directed[:, 1]
    rev = directed[:, 1] * len(V) + directed[:, 0]
    assert len(np.unique(keys)) == len(keys)
    assert set(keys.tolist()) == set(rev.tolist())
    # the faces tile the sphere: total spherical area 4 pi (up to the flat-triangle deficit, small at high levels)
    area = 0.5 * np.linalg.norm(n, axis=1).sum()
    assert 0.6 * 4 * math.pi < area <= 4 * math.pi


@pytest.mark.parametrize("level", LEVELS)
def test_near_uniform_spacing(level):
    V, _ = icosphere(level)
    E = ico.icosphere_edges(level)
    ang = np.arccos(np.clip(np.einsum("ij,ij->i", V[E[:, 0]], V[E[:, 1]]), -1, 1))
    ratio = ang.min() / ang.max()
    # the icosahedron is exactly uniform; midpoint subdivision converges to ~0.837 (measured 0.881 .. 0.8375)
    assert ratio > (0.999 if level == 0 else 0.83)
    # every vertex has 5 or 6 neighbours (12 of them have 5)
    deg = np.bincount(E.ravel(), minlength=len(V))
    assert set(deg.tolist()) <= {5, 6} and (deg == 5).sum() == 12
    # covering: no direction is farther than one edge from its nearest vertex
    d = np.random.default_rng(0).normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    nearest = V[ico.nearest_direction(d, level)]
    assert np.arccos(np.clip(np.einsum("ij,ij->i", d, nearest), -1, 1)).max() < ang.max()


def test_levels_nest_and_cache_returns_copies():
    V2, F2 = icosphere(2)
    V3, _ = icosphere(3)
    np.testing.assert_array_equal(V3[:162], V2)
    V2[:] = 0.0
    F2[:] = 0
    V2b, F2b = icosphere(2)
    assert np.all(np.linalg.norm(V2b, axis=1) > 0.99) and F2b.max() == 161
    assert ico.nearest_direction(V2b[17], 2) == 17


@pytest.mark.parametrize("bad", [-1, 9, 1.5, True, "2"])
def test_bad_level(bad):
    with pytest.raises(ValueError):
        icosphere(bad)


# ---------------------------------------------------------------------------------------------------- direction model
def test_known_orientations():
    # pitch 0, yaw 0: looking along world +x; image right = world -y, image down = world -z
    R = ico.rotation_from_pitch_yaw(0.0, 0.0)
    np.testing.assert_allclose(R, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-15)
    # yaw 90 deg: looking along world +y, image right = world +x
    R = ico.rotation_from_pitch_yaw(0.0, math.pi / 2)
    np.testing.assert_allclose(R[:, 2], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(R[:, 0], [1, 0, 0], atol=1e-15)
    assert ico.direction_to_pitch_yaw([0, 1, 1]) == pytest.approx((math.pi / 4, math.pi / 2))
    np.testing.assert_allclose(ico.pitch_yaw_to_direction(-math.pi / 6, math.pi), [-math.sqrt(3) / 2, 0, -0.5],
                               atol=1e-15)


def test_pitched_camera_sees_up_as_image_up():
    """A point above the optical axis projects above the image centre; one to the camera's right, right of it."""
    cam = Camera.from_hfov(64, 48, math.radians(90))
    for pitch, yaw in [(0.3, 1.0), (-0.6, -2.5), (0.0, 3.1)]:
        T = se3.make_pose(ico.rotation_from_pitch_yaw(pitch, yaw), [1.0, -2.0, 1.5])
        d = ico.pitch_yaw_to_direction(pitch, yaw)
        up = T[:3, 3] + 4 * d + [0, 0, 0.5]
        right = T[:3, 3] + 4 * d + 0.5 * np.array([math.sin(yaw), -math.cos(yaw), 0.0])
        (uv_up, uv_right), z = cam.project(se3.transform_points(se3.inverse(T), np.stack([up, right])))
        assert np.all(z > 0)
        assert uv_up[1] < cam.cy and abs(uv_up[0] - cam.cx) < 1e-9
        assert uv_right[0] > cam.cx and abs(uv_right[1] - cam.cy) < 1e-9


def test_vertical_is_deterministic():
    for sign in (1.0, -1.0):
        d = np.array([0.0, 0.0, sign])
        p, y = ico.direction_to_pitch_yaw(d)
        assert (p, y) == (sign * math.pi / 2, 0.0)
        R = ico.rotation_from_direction(d)
        np.testing.assert_allclose(R[:, 0], [0, -1, 0], atol=1e-15)
        np.testing.assert_allclose(R, ico.rotation_from_pitch_yaw(p, y), atol=1e-15)
        # a hair off vertical (below VERTICAL_EPS) gives the same answer
        np.testing.assert_allclose(ico.rotation_from_direction(d + [1e-13, -3e-13, 0]), R, atol=1e-12)
        assert abs(np.linalg.det(R) - 1) < 1e-15
        # any in-plane rotation of a vertical camera is roll-free: the yaw comes from the camera x axis
        for yaw in (0.0, 1.0, -2.0, math.pi):
            Ry = ico.rotation_from_pitch_yaw(sign * math.pi / 2, yaw)
            p2, y2, r2 = ico.pitch_yaw_from_rotation(Ry)
            assert r2 == 0.0 and abs(p2 - sign * math.pi / 2) < 1e-15
            np.testing.assert_allclose(ico.rotation_from_pitch_yaw(p2, y2), Ry, atol=1e-12)


def test_yaw_range_is_half_open():
    for d in ([-1.0, -0.0, 0.0], [-1.0, -1e-17, 0.3], [-1.0, 0.0, 0.0]):
        assert ico.direction_to_pitch_yaw(d)[1] == math.pi
    assert ico.pitch_yaw_from_rotation(ico.rotation_from_pitch_yaw(0.2, -math.pi))[1] == pytest.approx(math.pi)


def test_bad_direction():
    with pytest.raises(PoseError):
        ico.direction_to_pitch_yaw([0.0, 0.0, 0.0])
    with pytest.raises(PoseError):
        ico.rotation_from_direction([np.nan, 0.0, 1.0])
    with pytest.raises(PoseError):
        ico.rotation_from_direction([1.0, 0.0])


def test_batched_icosphere_directions():
    V, _ = icosphere(2)
    p, y = ico.direction_to_pitch_yaw(V)
    assert p.shape == y.shape == (162,)
    np.testing.assert_allclose(ico.pitch_yaw_to_direction(p, y), V, atol=1e-12)
    R = ico.rotation_from_direction(V)
    np.testing.assert_allclose(R[..., 2], V, atol=1e-15)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    assert np.all(np.abs(R[:, 2, 0]) < 1e-15)  # camera x horizontal
    _, _, roll = ico.pitch_yaw_from_rotation(R)
    assert np.abs(roll).max() < 1e-12


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


angles_pitch = st.floats(-math.pi / 2 + 1e-6, math.pi / 2 - 1e-6)
angles_yaw = st.floats(-math.pi, math.pi)
unit_f = st.floats(-1.0, 1.0)


@SETTINGS
@given(angles_pitch, angles_yaw)
def test_prop_pitch_yaw_round_trip(pitch, yaw):
    d = ico.pitch_yaw_to_direction(pitch, yaw)
    assert abs(np.linalg.norm(d) - 1) < 1e-15
    p2, y2 = ico.direction_to_pitch_yaw(d)
    assert abs(p2 - pitch) < 1e-12
    assert abs(_wrap(y2 - yaw)) < 1e-9 / max(math.cos(pitch), 1e-6)
    assert -math.pi < y2 <= math.pi


@SETTINGS
@given(st.tuples(unit_f, unit_f, unit_f).filter(lambda v: np.linalg.norm(v) > 1e-3))
def test_prop_direction_round_trip_and_rotation(v):
    d = np.asarray(v) / np.linalg.norm(v)
    p, y = ico.direction_to_pitch_yaw(v)  # un-normalised input is normalised
    np.testing.assert_allclose(ico.pitch_yaw_to_direction(p, y), d, atol=1e-12)
    R = ico.rotation_from_direction(v)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(R) - 1) < 1e-12
    np.testing.assert_allclose(R[:, 2], d, atol=1e-15)
    assert abs(R[2, 0]) < 1e-15  # camera x horizontal: roll 0
    assert R[2, 1] <= 1e-15  # image down points down
    np.testing.assert_allclose(R, ico.rotation_from_pitch_yaw(p, y), atol=1e-12)
    p2, y2, r2 = ico.pitch_yaw_from_rotation(R)
    assert abs(p2 - p) < 1e-12 and abs(_wrap(y2 - y)) < 1e-9 and abs(r2) < 1e-12


@SETTINGS
@given(angles_pitch, angles_yaw, st.floats(-math.pi + 1e-9, math.pi))
def test_prop_pitch_yaw_roll_from_rotation(pitch, yaw, roll):
    Rz = se3.so3_exp([0.0, 0.0, roll])
    R = ico.rotation_from_pitch_yaw(pitch, yaw) @ Rz
    p2, y2, r2 = ico.pitch_yaw_from_rotation(R)
    assert abs(p2 - pitch) < 1e-12
    tol = 1e-9 / max(math.cos(pitch), 1e-6)  # yaw and roll lose digits as the axis nears vertical
    assert abs(_wrap(y2 - yaw)) < tol and abs(_wrap(r2 - roll)) < tol
    assert -math.pi < y2 <= math.pi and -math.pi < r2 <= math.pi
    np.testing.assert_allclose(ico.rotation_from_pitch_yaw(p2, y2) @ se3.so3_exp([0, 0, r2]), R, atol=1e-9)

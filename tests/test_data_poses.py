"""Pose files: load_pose_file (4x4 or one TUM line), Open3D logs, flattened matrices, interpolation."""
from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.data import load_pose_file, read_flat_matrices, read_open3d_log, write_open3d_log
from iglnav_geo.data.poses import interpolate_trajectory
from iglnav_geo.errors import DataError, PoseError
from iglnav_geo.geometry import se3


def test_load_pose_file_matrix_and_tum(tmp_path, rng):
    T = se3.se3_exp(rng.normal(size=6))
    (tmp_path / "m.txt").write_text("# camera-to-world\n" + "\n".join(" ".join(f"{x:.17g}" for x in r) for r in T))
    np.testing.assert_allclose(load_pose_file(tmp_path / "m.txt"), T, atol=1e-12)
    v = se3.pose_to_tum(T)
    (tmp_path / "t8.txt").write_text("1305031102.175304 " + " ".join(f"{x:.17g}" for x in v) + "\n")
    (tmp_path / "t7.txt").write_text(" ".join(f"{x:.17g}" for x in v) + "\n")
    (tmp_path / "f16.txt").write_text(" ".join(f"{x:.17g}" for x in T.reshape(-1)) + "\n")
    for name in ("t8.txt", "t7.txt", "f16.txt"):
        np.testing.assert_allclose(load_pose_file(tmp_path / name), T, atol=1e-9)
    (tmp_path / "m34.txt").write_text("\n".join(" ".join(f"{x:.17g}" for x in r) for r in T[:3]))
    np.testing.assert_allclose(load_pose_file(tmp_path / "m34.txt"), T, atol=1e-12)


@pytest.mark.parametrize("text,match", [
    ("1 2 3 4 5\n", "line 1"),
    ("0 0 0 0 0 0 2\n", "quaternion has norm"),
    ("1 0 0 0\n0 1 0 0\n0 0 1\n0 0 0 1\n", "line 3"),
    ("1 0 0 x\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "'x' is not a number"),
    ("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "not orthonormal"),
    ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n", "last row"),
    ("", "empty"),
])
def test_load_pose_file_errors(tmp_path, text, match):
    (tmp_path / "p.txt").write_text(text)
    with pytest.raises(PoseError, match=match) as e:
        load_pose_file(tmp_path / "p.txt")
    assert "p.txt" in str(e.value)


def test_load_pose_file_missing(tmp_path):
    with pytest.raises(DataError, match="not found"):
        load_pose_file(tmp_path / "none.txt")


def test_open3d_log_and_flat_round_trip(tmp_path, rng):
    P = np.stack([se3.se3_exp(rng.normal(size=6)) for _ in range(4)])
    write_open3d_log(tmp_path / "t.log", P)
    ids, Q = read_open3d_log(tmp_path / "t.log")
    assert list(ids) == [0, 1, 2, 3]
    np.testing.assert_allclose(Q, P, atol=1e-12)
    np.savetxt(tmp_path / "traj.txt", P.reshape(4, 16))
    np.testing.assert_allclose(read_flat_matrices(tmp_path / "traj.txt"), P, atol=1e-12)
    (tmp_path / "bad.log").write_text("0 0\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(PoseError, match="bad.log line 1"):
        read_open3d_log(tmp_path / "bad.log")


def test_interpolate_trajectory(rng):
    phi, v = rng.normal(size=3) * 0.5, rng.normal(size=3)
    truth = lambda s: se3.make_pose(se3.so3_exp(phi * s), v * s)  # noqa: E731
    t = np.linspace(0, 1, 11)
    P = np.stack([truth(s) for s in t])  # constant angular rate, linear translation: interpolation is exact
    q = np.array([-0.1, 0.0, 0.05, 0.55, 1.0, 1.2])
    out, ok = interpolate_trajectory(q, t, P)
    assert list(ok) == [False, True, True, True, True, False]
    for k in np.nonzero(ok)[0]:
        np.testing.assert_allclose(out[k], truth(q[k]), atol=1e-9)
    _, ok = interpolate_trajectory([0.05], t, P, max_gap=0.05)
    assert not ok[0]

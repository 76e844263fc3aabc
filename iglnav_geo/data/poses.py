"""Pose and trajectory text files: one 4x4 matrix, TUM trajectories, flattened-matrix lists, Open3D ``.log``.

Every pose that comes in is checked by :func:`iglnav_geo.geometry.se3.validate_pose` (finite, last row 0 0 0 1,
rotation orthonormal within ``se3.ORTHONORMAL_TOL``); errors name the file and the line.

Formats
- 4x4 matrix file (7-Scenes ``.pose.txt``, ScanNet ``pose/*.txt``): 4 lines of 4 numbers (a 3x4 without the last
  row is accepted too); ``#`` comments and blank lines are skipped.
- TUM trajectory: ``timestamp tx ty tz qx qy qz qw`` per line (quaternion order x y z w), ``#`` comments.
- one TUM pose (the CLI's POSE argument may hold it): ``[timestamp] tx ty tz qx qy qz qw``.
- flattened matrices (NICE-SLAM ``traj.txt``): 16 numbers per line, row-major.
- Open3D / Redwood log (``trajectory.log``, ``odometry.log``): per frame a header line of 3 integers then 4 lines
  of the 4x4 matrix.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable, Optional, Sequence, Union

import numpy as np

from iglnav_geo.errors import DataError, PoseError
from iglnav_geo.geometry import se3

PathLike = Union[str, "os.PathLike[str]"]


def read_pose_lines(path: PathLike, what: str, expected: str) -> list[tuple[int, list[str]]]:
    """Non-blank, non-comment lines of a text file as ``(line_number, fields)`` (1-based line numbers)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{what} not found", str(path), expected)
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise DataError(f"{what} is not a text file", str(path), expected) from None
    out = []
    for n, line in enumerate(text.splitlines(), start=1):
        s = line.split("#", 1)[0].replace(",", " ").strip()
        if s:
            out.append((n, s.split()))
    return out


def parse_floats(fields: Sequence[str], path: PathLike, line: int, expected: str) -> np.ndarray:
    try:
        v = np.array([float(f) for f in fields], dtype=np.float64)
    except ValueError:
        bad = next(f for f in fields if not _is_float(f))
        raise PoseError(f"'{bad}' is not a number", f"{path} line {line}", expected) from None
    if not np.all(np.isfinite(v)):
        raise PoseError("pose holds NaN or infinite values", f"{path} line {line}", f"finite numbers ({expected})")
    return v


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _checked(T: np.ndarray, where: str) -> np.ndarray:
    return se3.validate_pose(T, where=where)


# ---------------------------------------------------------------------------------------------------- one matrix
def read_matrix_file(path: PathLike, rows: int = 4) -> np.ndarray:
    """A text file holding one 4x4 pose (or 3x4 without the last row) -> validated ``(4, 4)`` float64."""
    exp = "4 lines of 4 numbers (a 4x4 camera-to-world matrix)"
    lines = read_pose_lines(path, "pose file", exp)
    if len(lines) not in (3, 4):
        where = f"{path} line {lines[-1][0]}" if lines else str(path)
        raise PoseError(f"pose file has {len(lines)} rows", where, exp)
    M = np.eye(4)
    for r, (n, fields) in enumerate(lines):
        if len(fields) != 4:
            raise PoseError(f"pose row has {len(fields)} values", f"{path} line {n}", exp)
        M[r] = parse_floats(fields, path, n, exp)
    return _checked(M, f"{path} line {lines[0][0]}-{lines[-1][0]}")


def load_pose_file(path: PathLike) -> np.ndarray:
    """The CLI's POSE argument: a 4x4 camera-to-world matrix file (as 7-Scenes ``.pose.txt``), a file with one
    TUM line ``[timestamp] tx ty tz qx qy qz qw``, or 16 numbers on one line (row-major) -> ``(4, 4)``."""
    exp = "a 4x4 camera-to-world matrix (4 lines of 4 numbers) or one TUM line '[timestamp] tx ty tz qx qy qz qw'"
    lines = read_pose_lines(path, "pose file", exp)
    if not lines:
        raise PoseError("pose file is empty", str(path), exp)
    if len(lines) == 1:
        n, fields = lines[0]
        if len(fields) in (7, 8):
            v = parse_floats(fields, path, n, exp)
            return _tum_pose(v[-7:], path, n)
        if len(fields) in (12, 16):
            v = parse_floats(fields, path, n, exp)
            M = np.eye(4)
            M[: len(fields) // 4] = v.reshape(-1, 4)
            return _checked(M, f"{path} line {n}")
        raise PoseError(f"pose line has {len(fields)} values", f"{path} line {n}", exp)
    if len(lines) in (3, 4) and all(len(f) == 4 for _, f in lines):
        return read_matrix_file(path)
    bad = next(((n, f) for n, f in lines if len(f) != 4), lines[-1])
    raise PoseError(f"pose file has {len(lines)} lines, line has {len(bad[1])} values", f"{path} line {bad[0]}", exp)


def _tum_pose(v7: np.ndarray, path: PathLike, line: int) -> np.ndarray:
    q = v7[3:]
    nq = float(np.linalg.norm(q))
    if abs(nq - 1.0) > 1e-2:  # a unit quaternion, within text rounding
        raise PoseError(f"quaternion has norm {nq:.4g}", f"{path} line {line}", "a unit quaternion qx qy qz qw")
    return _checked(se3.pose_from_tum(v7), f"{path} line {line}")


# ---------------------------------------------------------------------------------------------------- TUM
def read_tum_trajectory(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """TUM trajectory -> ``(timestamps (N,), poses (N, 4, 4))`` in file order."""
    exp = "'timestamp tx ty tz qx qy qz qw' (8 values) per line"
    lines = read_pose_lines(path, "trajectory file", exp)
    ts = np.empty(len(lines))
    poses = np.empty((len(lines), 4, 4))
    for i, (n, fields) in enumerate(lines):
        if len(fields) != 8:
            raise PoseError(f"trajectory line has {len(fields)} values", f"{path} line {n}", exp)
        v = parse_floats(fields, path, n, exp)
        ts[i] = v[0]
        poses[i] = _tum_pose(v[1:], path, n)
    return ts, poses


def write_tum_trajectory(path: PathLike, timestamps: Iterable[float], poses: Iterable[np.ndarray]) -> None:
    """Write ``timestamp tx ty tz qx qy qz qw`` lines (atomically). ``poses``: ``(N, 4, 4)``."""
    from iglnav_geo.io_utils import atomic_write_text

    ts = np.asarray(list(timestamps) if not isinstance(timestamps, np.ndarray) else timestamps, dtype=np.float64)
    P = np.asarray(list(poses) if not isinstance(poses, np.ndarray) else poses, dtype=np.float64).reshape(-1, 4, 4)
    if ts.shape != (P.shape[0],):
        raise DataError(f"{ts.size} timestamps for {P.shape[0]} poses", str(path), "one timestamp per pose")
    rows = ["# timestamp tx ty tz qx qy qz qw"]
    for t, T in zip(ts, P):
        v = se3.pose_to_tum(T)
        rows.append(f"{t:.6f} " + " ".join(f"{x:.9g}" for x in v))
    atomic_write_text(path, "\n".join(rows) + "\n")


# ---------------------------------------------------------------------------------------------------- lists
def read_flat_matrices(path: PathLike) -> np.ndarray:
    """One row-major 4x4 (16 numbers) per line (NICE-SLAM ``traj.txt``) -> ``(N, 4, 4)``."""
    exp = "16 numbers per line (a row-major 4x4 camera-to-world matrix)"
    lines = read_pose_lines(path, "trajectory file", exp)
    out = np.empty((len(lines), 4, 4))
    for i, (n, fields) in enumerate(lines):
        if len(fields) != 16:
            raise PoseError(f"trajectory line has {len(fields)} values", f"{path} line {n}", exp)
        out[i] = _checked(parse_floats(fields, path, n, exp).reshape(4, 4), f"{path} line {n}")
    return out


def read_open3d_log(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Open3D / Redwood ``.log`` -> ``(frame_ids (N,) int, poses (N, 4, 4))``.

    Each block: a header of 3 integers (Open3D keeps it as metadata; in a trajectory the first is the frame index,
    which is what ``frame_ids`` returns) then 4 lines of the camera-to-world matrix.
    """
    exp = "blocks of a 3-integer header line and 4 lines of 4 numbers"
    lines = read_pose_lines(path, "log file", exp)
    if len(lines) % 5 != 0:
        raise PoseError(f"log file has {len(lines)} lines", f"{path} line {lines[-1][0] if lines else 0}",
                        f"a multiple of 5 ({exp})")
    ids, poses = [], []
    for b in range(0, len(lines), 5):
        n, head = lines[b]
        if len(head) != 3 or not all(_is_int(h) for h in head):
            raise PoseError(f"log header line has {len(head)} values {' '.join(head)!r}", f"{path} line {n}",
                            "3 integers")
        M = np.empty((4, 4))
        for r in range(4):
            nn, fields = lines[b + 1 + r]
            if len(fields) != 4:
                raise PoseError(f"pose row has {len(fields)} values", f"{path} line {nn}", exp)
            M[r] = parse_floats(fields, path, nn, exp)
        poses.append(_checked(M, f"{path} line {lines[b + 1][0]}-{lines[b + 4][0]}"))
        ids.append(int(head[0]))
    return np.array(ids, dtype=np.int64), np.array(poses).reshape(-1, 4, 4)


def write_open3d_log(path: PathLike, poses: np.ndarray, ids: Optional[Sequence[int]] = None) -> None:
    """Write an Open3D trajectory ``.log`` (header ``i i n`` per frame, as Open3D writes a trajectory)."""
    from iglnav_geo.io_utils import atomic_write_text

    P = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    ids = list(range(len(P))) if ids is None else list(ids)
    rows = []
    for i, T in zip(ids, P):
        rows.append(f"{i} {i} {len(P)}")
        rows.extend(" ".join(f"{x:.17g}" for x in r) for r in T)
    atomic_write_text(path, "\n".join(rows) + "\n")


def _is_int(s: str) -> bool:
    try:
        int(s)
        return True
    except ValueError:
        return False


def interpolate_trajectory(t_query: np.ndarray, t: np.ndarray, poses: np.ndarray,
                           max_gap: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Poses at ``t_query`` by slerp/linear interpolation between the bracketing samples of ``(t, poses)``.

    Returns ``(poses (M, 4, 4), valid (M,) bool)``; a query outside ``[t[0], t[-1]]`` or whose bracketing samples
    are more than ``max_gap`` seconds apart is invalid (its pose is NaN). The readers' argument order around
    :func:`iglnav_geo.geometry.se3.interpolate_trajectory`, which does the maths.
    """
    t_query = np.asarray(t_query, dtype=np.float64).reshape(-1)
    if np.asarray(t).size == 0:
        return np.full((t_query.size, 4, 4), np.nan), np.zeros(t_query.size, dtype=bool)
    return se3.interpolate_trajectory(t, poses, t_query, max_gap=max_gap if np.isfinite(max_gap) else None)

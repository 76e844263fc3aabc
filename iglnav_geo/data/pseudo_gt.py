"""SfM pseudo ground truth (Brachmann et al., ICCV 2021) for 7-Scenes: reading, Umeyama similarity alignment to
the KinectFusion trajectory, and conversion to depth-camera poses through the colour calibration.

File: one line per image ``seq-NN/frame-XXXXXX.color.png qw qx qy qz tx ty tz focal``: COLMAP world-to-camera of
the COLOUR camera in the SfM model's own world (metric up to a similarity). ``#`` comments are skipped.

:func:`sfm_depth_poses` does the whole chain for a reader: the SfM colour poses of the dataset's frames (matched by
sequence and frame number, plus ``frame_offset`` for a renumbered segment), one Sim(3) ``T_kf_sfm`` fitted by
Umeyama to the KinectFusion colour-camera poses (``T_world_depth @ inv(T_colour_depth)``), the aligned colour
poses turned into depth-camera poses (``T_world_colour @ T_colour_depth``), and the alignment residual. The fit
uses the centres and points 2 m along each camera's axes (:func:`align_similarity`), so it fixes the rotation as
well as the path.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from iglnav_geo.errors import DataError, PoseError
from iglnav_geo.geometry.align import apply_similarity, fit_similarity  # noqa: F401 (apply_similarity: public here too)

SFM_GLOB = "sfm-*.txt"
_NAME_RE = re.compile(r"^(?:(?P<seq>seq-?\d+)/)?frame-(?P<num>\d+)\.color\.(?:png|jpg)$")
LEVER_M = 2.0      # metres: the axis points of the alignment (align_similarity)
EXPECTED = "'seq-NN/frame-XXXXXX.color.png qw qx qy qz tx ty tz focal' per line"


@dataclass
class SfmPoses:
    """Colour-camera poses of one SfM pseudo-ground-truth file."""

    path: Path
    keys: list[tuple[Optional[str], int]]     # (sequence or None, frame number) per line
    lines: list[int]                          # 1-based line numbers
    T_sfm_colour: np.ndarray                  # (N, 4, 4) camera-to-world in the SfM world
    focal: np.ndarray                         # (N,) pixels

    def index(self) -> dict:
        return {k: i for i, k in enumerate(self.keys)}


def read_sfm_poses(path) -> SfmPoses:
    from iglnav_geo.data.poses import parse_floats, read_pose_lines
    from iglnav_geo.geometry import se3

    path = Path(path)
    rows = read_pose_lines(path, "pseudo ground truth file", EXPECTED)
    if not rows:
        raise PoseError("pseudo ground truth file has no poses", str(path), EXPECTED)
    keys, lines, T, foc = [], [], [], []
    for n, fields in rows:
        m = _NAME_RE.match(fields[0])
        if m is None:
            raise PoseError(f"image name '{fields[0]}' does not name a 7-Scenes frame", f"{path} line {n}",
                            "seq-NN/frame-XXXXXX.color.png")
        if len(fields) != 9:
            raise PoseError(f"pseudo ground truth line has {len(fields)} values", f"{path} line {n}", EXPECTED)
        v = parse_floats(fields[1:], path, n, EXPECTED)
        q = v[:4]
        nq = float(np.linalg.norm(q))
        if abs(nq - 1.0) > 1e-2:
            raise PoseError(f"quaternion has norm {nq:.4g}", f"{path} line {n}", "a unit quaternion qw qx qy qz")
        R_cw = se3.quat_to_rot(np.r_[q[1:], q[0]] / nq)             # TUM order x y z w
        T_cw = se3.make_pose(R_cw, v[4:7])
        T.append(se3.inverse(T_cw))
        foc.append(v[7])
        seq = m.group("seq")
        keys.append((None if seq is None else _seq_key(seq), int(m.group("num"))))
        lines.append(n)
    return SfmPoses(path, keys, lines, np.stack(T), np.array(foc))


def _seq_key(name: str) -> str:
    m = re.search(r"(\d+)$", name)
    return f"seq-{int(m.group(1)):02d}" if m else name


def find_sfm_file(data_path: Path) -> Optional[Path]:
    from iglnav_geo.data.calibration import companion_dirs

    for d in companion_dirs(Path(data_path)):
        hits = sorted(d.glob(SFM_GLOB)) if d.is_dir() else []
        if hits:
            return hits[0]
    return None


def infer_frame_offset(data_path: Path, n_frames: int) -> int:
    """A renumbered segment's first frame number from a folder name ending in ``-FIRST-LAST`` (as
    ``7scenes-redkitchen-300-499``) when ``LAST - FIRST + 1`` is the number of frames; else 0."""
    m = re.search(r"-(\d+)-(\d+)$", Path(data_path).name)
    if m and int(m.group(2)) - int(m.group(1)) + 1 == n_frames:
        return int(m.group(1))
    return 0


def align_similarity(src: np.ndarray, dst: np.ndarray, lever: float = LEVER_M,
                     iterations: int = 5) -> tuple[np.ndarray, np.ndarray, float]:
    """Umeyama Sim(3) ``(R, t, s)`` with ``dst ~= s R src + t`` from two ``(N, 4, 4)`` camera-to-world
    trajectories: their centres and, per camera, the three points ``lever`` metres (of ``dst``; ``lever / s`` in
    ``src``'s units, ``s`` refined over ``iterations`` fits from the centres' fit) along its axes, so the fit is
    a similarity of the poses: the axis points fix the rotation, the centres the scale and translation. (Centres
    alone leave the rotation about a near-straight path loosely fixed: on 7-Scenes redkitchen 0..299 they let the
    rotations disagree by 6.1 deg median; with the axis points at the scene's depth, 2 m, by 1.6 deg.)
    """
    def pts(T, L):
        c = T[:, :3, 3]
        return np.concatenate([c] + ([c + L * T[:, :3, k] for k in range(3)] if L > 0 else []))

    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    R, t, s = fit_similarity(src[:, :3, 3], dst[:, :3, 3], with_scale=True)
    for _ in range(iterations):   # the source's lever in its own units (lever / s): the fit stays a similarity
        R, t, s = fit_similarity(pts(src, lever / s), pts(dst, lever), with_scale=True)
    return R, t, s


def trajectory_agreement(A: np.ndarray, B: np.ndarray) -> dict:
    """Per-pose position (m) and rotation (deg) differences of two aligned trajectories: medians, RMSE, max."""
    from iglnav_geo.geometry import se3

    dt = np.linalg.norm(A[:, :3, 3] - B[:, :3, 3], axis=1)
    dr = np.degrees([float(se3.rotation_angle(a[:3, :3].T @ b[:3, :3])) for a, b in zip(A, B)])
    return {"median_m": float(np.median(dt)), "rmse_m": float(np.sqrt(np.mean(dt ** 2))), "max_m": float(dt.max()),
            "median_deg": float(np.median(dr)), "rmse_deg": float(np.sqrt(np.mean(dr ** 2))),
            "max_deg": float(dr.max())}


def sfm_depth_poses(sfm: SfmPoses, frame_keys: Sequence[tuple[Optional[str], int]], T_kf_depth: np.ndarray,
                    calib, frame_offset: int = 0, where: str = "", lever: float = LEVER_M) -> tuple[np.ndarray, dict]:
    """Depth-camera poses ``(N, 4, 4)`` in the KinectFusion world from the SfM colour poses (module docstring),
    and a JSON-able report of the alignment (scale, residual before/after, frames used).

    ``frame_keys``: (sequence folder name or None, file frame number) per dataset frame; ``T_kf_depth``: the
    dataset's KinectFusion depth-camera poses (its own world) that the similarity is fitted to."""
    idx = sfm.index()
    seqs = {k[0] for k in sfm.keys}
    pick = []
    for j, (seq, num) in enumerate(frame_keys):
        s = _seq_key(seq) if seq and seq.startswith("seq") else None
        key = (s, num + frame_offset)
        if key not in idx and s is None and len(seqs) == 1:
            key = (next(iter(seqs)), num + frame_offset)
        if key not in idx:
            first = min(sfm.lines)
            raise PoseError(f"no pseudo ground truth for frame {num} (file frame {num + frame_offset}"
                            f"{', ' + s if s else ''}); the file's first line names "
                            f"{sfm.keys[0][0] or ''}/frame-{sfm.keys[0][1]:06d}", f"{sfm.path} line {first}",
                            f"image names matching the sequence {where} (frame offset {frame_offset})")
        pick.append(idx[key])
    T_sfm_colour = sfm.T_sfm_colour[pick]
    T_kf_colour = np.asarray(T_kf_depth, np.float64) @ calib.T_depth_colour
    if len(pick) < 3:
        raise DataError(f"{len(pick)} frame(s) to align the pseudo ground truth with", where, "at least 3 frames")
    R, t, s = align_similarity(T_sfm_colour, T_kf_colour, lever)
    aligned = apply_similarity(R, t, s, T_sfm_colour)
    depth = aligned @ calib.T_colour_depth
    report = {"file": str(sfm.path), "frames_aligned": len(pick), "frame_offset": int(frame_offset),
              "similarity": {"scale": float(s), "R": R.tolist(), "t": t.tolist(), "lever_m": float(lever)},
              "residual_after_alignment": trajectory_agreement(aligned, T_kf_colour),
              "focal_median_px": float(np.median(sfm.focal[pick]))}
    return depth, report

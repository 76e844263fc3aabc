"""The trajectory smoother of slam (iglnav_geo.odometry.smoother): per-frame registrations whose error lies along the
weak rotation / sideways-shift direction of depth registration are pulled onto a smooth camera path, the well
measured directions stay with the data, and a real change of motion is not smeared away."""
from __future__ import annotations

import numpy as np

from iglnav_geo.geometry.se3 import make_pose, so3_exp


def _points_ahead(depth: float = 0.75, n: int = 400, seed: int = 0) -> np.ndarray:
    """A patch of ``n`` points ``depth`` ahead of the camera."""
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-0.3, 0.3, (n, 2)), depth + rng.normal(0, 0.05, n)]


def _turning_camera(n: int) -> np.ndarray:
    """A camera that mostly turns (1.7 deg per frame) while its centre moves 3 mm per frame."""
    return np.stack([make_pose(so3_exp([0.2 * np.sin(i / 30), 0.03 * i, 0.0]), [0.003 * i, 0.05 * np.sin(i / 40), 0])
                     for i in range(n)])


def _perturbed(gt: np.ndarray, Hb: np.ndarray, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(np.linalg.inv(Hb))
    out = gt.copy()
    for i in range(1, len(gt)):
        d = L @ rng.normal(size=6)  # (omega, v) drawn from the registration's own covariance
        out[i, :3, :3] = gt[i, :3, :3] @ so3_exp(d[:3])
        out[i, :3, 3] = gt[i, :3, 3] + gt[i, :3, :3] @ d[3:]
    return out


def test_point_information_is_the_sum_of_the_point_to_point_rows():
    """Rows ``[-[p]x, I]`` per point (Open3D's odometry information has the same form), normalised per point."""
    from iglnav_geo.odometry.smoother import point_information

    P = _points_ahead(1.5, 50)
    H = np.zeros((6, 6))
    for x, y, z in P:
        J = np.array([[0, z, -y, 1, 0, 0], [-z, 0, x, 0, 1, 0], [y, -x, 0, 0, 0, 1]], float)
        H += J.T @ J
    np.testing.assert_allclose(point_information(P, 0.003), H / (len(P) * 0.003 ** 2), rtol=1e-10)
    assert point_information(np.zeros((0, 3)), 0.003) is None
    # the weak direction: a turn about y with the sideways shift that mimics it (pivot at the patch)
    w, V = np.linalg.eigh(point_information(P, 0.003))
    weak = V[:, 0] / np.linalg.norm(V[:, 0][[1, 3]])
    assert w[0] < 0.05 * w[-1] and abs(abs(weak[3] / weak[1]) - 1.5) < 0.2, (w, weak)


def test_smoother_removes_jitter_along_the_weak_direction():
    from iglnav_geo.odometry import path_length, rpe
    from iglnav_geo.odometry.smoother import SmoothConfig, point_information, smooth_poses

    gt = _turning_camera(200)
    Hb = point_information(_points_ahead(), 0.003)
    meas = _perturbed(gt, Hb, 1)
    out = smooth_poses(meas, [Hb] * len(gt), SmoothConfig())
    before, after = rpe(meas, gt), rpe(out, gt)
    assert before > 0.01, before                 # centimetres of jitter per frame ...
    assert after < 0.2 * before and after < 0.002, (before, after)   # ... down to under 2 mm
    assert path_length(out) < 1.2 * path_length(gt) < path_length(meas)
    assert np.degrees(rpe(out, gt, 1, "rot")) < np.degrees(rpe(meas, gt, 1, "rot"))


def test_smoother_keeps_a_real_change_of_motion_and_a_cut():
    """The camera stops turning at frame 60 (a step of 1.7 deg per frame to none) with exact, strong data: the
    Huber kernel lets the change through. A cut (relocalization) between two frames joins nothing across it."""
    from iglnav_geo.odometry.smoother import SmoothConfig, point_information, smooth_poses

    n = 120
    gt = np.stack([make_pose(so3_exp([0.0, 0.03 * min(i, 60), 0.0]), [0.002 * i, 0, 0]) for i in range(n)])
    Hb = point_information(_points_ahead(n=2000), 0.001)
    out = smooth_poses(gt, [Hb] * n, SmoothConfig())
    dev = np.linalg.norm(out[:, :3, 3] - gt[:, :3, 3], axis=1)
    assert dev.max() < 0.002, dev.max()
    jump = gt.copy()
    jump[80:, :3, 3] += [0.3, 0.0, 0.0]            # a 30 cm jump between frames 79 and 80
    cuts = np.zeros(n - 1, bool)
    cuts[79] = True
    out = smooth_poses(jump, [Hb] * n, SmoothConfig(), cuts=cuts)
    np.testing.assert_allclose(out[:, :3, 3], jump[:, :3, 3], atol=0.002)


def test_slam_trajectory_is_smoothed_except_across_commanded_steps():
    """Slam.trajectory() smooths a zig-zag of frames between two keyframes (fallback information: no map
    registration here); frames that came with the source's motion prior (a robot's commanded step) are not linked
    by the constant-velocity model and keep their poses."""
    from iglnav_geo.odometry.slam import Slam, SlamConfig

    s = Slam(SlamConfig())
    zig = [make_pose(np.eye(3), [0.01 * i, 0.004 * (i % 2), 0.0]) for i in range(8)]
    s.graph.add_node(zig[0])
    s.keyframes.append(object())
    for T in zig:
        s._frames.append([0, np.linalg.inv(zig[0]) @ T, None, 0.0])
        s._info.append(None)
        s._cuts.append(False)
    y = s.trajectory()[:, 1, 3]
    assert np.abs(np.diff(y)).max() < 0.5 * 0.004, y
    s._cuts = [True] * len(zig)
    np.testing.assert_allclose(s.trajectory()[:, :3, 3], np.stack(zig)[:, :3, 3], atol=1e-9)

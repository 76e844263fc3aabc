"""SLAM's motion prior and keyframe blending (iglnav_geo.odometry.tracking.fuse_motion_prior,
SlamConfig.blend_keyframes): the prior decides the direction the registration leaves weak and leaves the strong ones
to the data; a frame between two keyframes follows both keyframes' corrections, so the trajectory has no step where
a keyframe's segment starts."""
from __future__ import annotations

import numpy as np

from iglnav_geo.geometry.se3 import make_pose, se3_exp, se3_log, so3_exp


def _info_of_points(P: np.ndarray) -> np.ndarray:
    """Open3D's point-to-point information matrix at identity: rotation first, rows [-[p]x, I] per point."""
    H = np.zeros((6, 6))
    for x, y, z in P:
        J = np.array([[0, z, -y, 1, 0, 0], [-z, 0, x, 0, 1, 0], [y, -x, 0, 0, 0, 1]], float)
        H += J.T @ J
    return H


def test_fused_pose_moves_along_the_weak_direction_only():
    """A small patch 1 m ahead: a sideways shift and a yaw nearly mimic each other (the weak direction). The registered
    pose is off along that direction and in depth; the prior (the truth here) corrects the weak direction and
    leaves the well-measured depth to the data."""
    from iglnav_geo.odometry.tracking import TrackConfig, fuse_motion_prior

    rng = np.random.default_rng(0)
    P = np.c_[rng.uniform(-0.05, 0.05, (400, 2)), 1.0 + rng.normal(0, 0.01, 400)]  # a small patch 1 m ahead
    H = _info_of_points(P)
    cfg = TrackConfig(motion_sigma_trans=0.003, motion_sigma_rot=0.02, data_sigma_m=0.002)
    weak = np.array([0.01, 0.0, 0.0, 0.0, -0.01, 0.0])     # (rho, phi): x shift with the yaw that mimics it
    T = se3_exp(weak + np.array([0.0, 0.0, 0.004, 0.0, 0.0, 0.0]))  # plus 4 mm in depth
    out = se3_log(fuse_motion_prior(T, np.eye(4), H, cfg))
    assert abs(out[0]) < 0.3 * 0.01 and abs(out[4]) < 0.3 * 0.01, out   # the weak direction follows the prior
    assert out[2] > 0.6 * 0.004, out                                    # the data keeps most of the depth offset
    exact = TrackConfig(motion_sigma_trans=0.003, data_sigma_m=0.0)   # data taken as exact: the registration
    np.testing.assert_allclose(fuse_motion_prior(T, np.eye(4), H, exact), T)


def test_fused_pose_is_the_registration_when_the_prior_agrees_or_the_information_is_empty():
    from iglnav_geo.odometry.tracking import TrackConfig, fuse_motion_prior

    cfg = TrackConfig(motion_sigma_trans=0.003)
    T = make_pose(so3_exp([0.01, -0.02, 0.005]), [0.01, 0.0, -0.02])
    H = _info_of_points(np.array([[0.1, 0.2, 1.0], [-0.3, 0.1, 1.5], [0.2, -0.2, 0.8], [0.0, 0.0, 2.0]]))
    np.testing.assert_allclose(fuse_motion_prior(T, T, H, cfg), T, atol=1e-12)
    np.testing.assert_allclose(fuse_motion_prior(T, np.eye(4), np.zeros((6, 6)), cfg), T)


def test_trajectory_blends_the_corrections_of_the_two_keyframes_around_a_frame():
    """Frames 0..4 between keyframes 0 (frame 0) and 1 (frame 4); the graph then moves keyframe 1 by 4 cm: frame 2
    moves by half of it, frame 4 by all of it, frame 0 not; without blending frames 1..3 keep the earlier
    keyframe's (zero) correction."""
    from iglnav_geo.odometry.slam import Slam, SlamConfig

    s = Slam(SlamConfig())
    s.config.smooth.enabled = False  # the blend alone (the smoother: tests/test_slam_smoother.py)
    poses = [make_pose(np.eye(3), [0.01 * i, 0.0, 0.0]) for i in range(5)]
    s.graph.add_node(poses[0])
    s.keyframes.append(object())
    s._frames.append([0, np.eye(4), None, 0.0])
    for T in poses[1:4]:
        s._frames.append([0, np.linalg.inv(poses[0]) @ T, None, 0.0])
    s._link_segment(poses[4])
    s.graph.add_node(poses[4])
    s._seg_start = len(s._frames)
    s._frames.append([1, np.eye(4), None, 0.0])
    s.graph.poses[1] = make_pose(np.eye(3), [0.04 + 0.04, 0.0, 0.0])   # keyframe 1 corrected by +4 cm in x
    x = s.trajectory()[:, 0, 3]
    np.testing.assert_allclose(x, [0.0, 0.02, 0.04, 0.06, 0.08], atol=1e-12)
    s.config.blend_keyframes = False
    np.testing.assert_allclose(s.trajectory()[:, 0, 3], [0.0, 0.01, 0.02, 0.03, 0.08], atol=1e-12)

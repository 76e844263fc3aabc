"""SLAM recovery and render reuse: a map refinement rejected from a drifted KISS-ICP pose (the correction too large)
is done again from the constant-velocity prediction and lands on the truth (SlamConfig.retry_from_motion); without
the retry the frame keeps the drifted pose. A pose-graph optimisation keeps the shared render
(SlamConfig.keep_render)."""
from __future__ import annotations

import numpy as np

from iglnav_geo.geometry.se3 import make_pose, so3_exp


def _slam_after(n, retry):
    """A Slam that tracked the first ``n`` frames of the synthetic room (point to plane), the next frame, and its
    pose where the map puts it: the last tracked pose moved by the true motion (the map is built from the tracked
    poses, which drift by millimetres from the truth)."""
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.odometry import OdometryConfig
    from iglnav_geo.odometry.run import Tracker
    from tests.test_odometry import _render, _room, _room_path

    gt = _room_path(60)[:n + 1]
    frames = _render(_room(), gt, cam=Camera(320, 240, 240.0, 240.0, 159.5, 119.5))
    cfg = OdometryConfig()
    cfg.slam.track.method = "point_to_plane"
    cfg.slam.retry_from_motion = retry
    tr = Tracker("slam", cfg)
    for f in frames[:n]:
        T, _ = tr.track(f)
    return tr.slam, frames[n], T @ np.linalg.inv(gt[n - 1]) @ gt[n]


def test_rejected_refinement_is_retried_from_the_motion_prediction():
    import kiss_icp  # noqa: F401
    from iglnav_geo.geometry.se3 import rotation_angle
    from iglnav_geo.odometry.kiss import Proposal

    for retry in (True, False):
        s, frame, G = _slam_after(12, retry)
        drifted = G @ make_pose(so3_exp([0.0, 0.05, 0.0]), [0.12, 0.0, 0.0])  # 12 cm / 2.9 deg off: rejected
        guess = G @ make_pose(so3_exp([0.005, 0.0, 0.0]), [0.0, 0.005, 0.01])  # the prediction: 1.1 cm off
        prop = Proposal(pose=drifted, health=s.kiss.reassess(
            Proposal(drifted, None, np.zeros((0, 3)), np.zeros((0, 3)), guess), drifted, "kiss-icp"),
            source=np.zeros((0, 3)), down=np.zeros((0, 3)), guess=guess)
        s._ref = None
        T, h, H, accepted = s._refine(frame, prop)
        E = np.linalg.inv(G) @ T
        err_m, err_deg = np.linalg.norm(E[:3, 3]), np.degrees(rotation_angle(E[:3, :3]))
        print(f"retry {retry}: {100 * err_m:.2f} cm / {err_deg:.2f} deg, counts {s.counts}")
        if retry:
            assert accepted and s.counts["refine_retried_accepted"] == 1
            assert err_m < 0.005 and err_deg < 0.3
        else:
            assert not accepted and s._refine_reasons == {"correction_too_large": 1}
            np.testing.assert_allclose(T, drifted)


def test_optimisation_keeps_the_shared_render_moved_with_the_current_keyframe():
    """SlamConfig.keep_render: after a pose-graph optimisation the shared map render stays, its pose moved by the
    current keyframe's correction (the map there moved with it); with the option off the next frame renders anew."""
    import gtsam  # noqa: F401
    import open3d  # noqa: F401
    from iglnav_geo.odometry.slam import SlamConfig
    from tests.test_slam import _three_keyframes

    for keep in (True, False):
        s, gt = _three_keyframes(SlamConfig(loops=False, keep_render=keep))
        assert s._dense_edges(s.keyframes[2]) == 1
        before = s.graph.poses[2].copy()
        s._ref = {"T": before.copy(), "rgbd": None, "coverage": 1.0}
        T = s._optimise(before)
        moved = np.linalg.norm(s.graph.poses[2][:3, 3] - before[:3, 3])
        assert moved > 0.005  # the dense edge pulled the keyframe (measured ~1 cm)
        np.testing.assert_allclose(T, s.graph.poses[2], atol=1e-9)
        if keep:
            np.testing.assert_allclose(s._ref["T"], s.graph.poses[2], atol=1e-9)
        else:
            assert s._ref is None

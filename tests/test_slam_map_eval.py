"""pipelines/slam_map_eval: the held-out depth error of a map made from estimated poses against the map made from
ground truth (how `map --poses slam` is judged)."""
from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.geometry.se3 import make_pose, so3_exp


def test_held_out_frames_are_never_mapped_and_evenly_spread():
    from iglnav_geo.pipelines.slam_map_eval import held_out_indices

    h = held_out_indices(200, map_every=4, n_held=20)
    assert len(h) == 20 and np.all(h % 4 != 0) and h.min() <= 3 and h.max() >= 195
    assert np.all(np.diff(h) >= 8)
    assert len(held_out_indices(10, 4, 20)) == 7  # fewer unmapped frames than asked: all of them


def test_ratio_is_one_at_ground_truth_and_grows_with_pose_error():
    """The synthetic room (2 mm depth noise): the same poses give ratio 1; held-out poses 3 cm / 1 deg off give a
    clearly larger error (ratio > 1.5; measured ~3-4)."""
    import open3d  # noqa: F401
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.pipelines.slam_map_eval import evaluate, held_out_indices
    from tests.test_odometry import _render, _room, _room_path

    gt = _room_path(24)
    frames = _render(_room(), gt, cam=Camera(160, 120, 120.0, 120.0, 79.5, 59.5))
    same = evaluate(frames, gt, slam_poses=gt.copy(), n_held=6)
    assert same["ratio"] == pytest.approx(1.0, abs=1e-6)
    assert same["gt_map"]["depth_error_mean_m"] < 0.01
    bad = gt.copy()
    for i in held_out_indices(len(gt), 4, 6):
        bad[i] = bad[i] @ make_pose(so3_exp([0.0, 0.017, 0.0]), [0.03, 0.0, 0.0])
    off = evaluate(frames, gt, slam_poses=bad, n_held=6)
    print("ratios", same["ratio"], off["ratio"])
    assert off["ratio"] > 1.5

"""The tracker under a robot's motion prior (the commanded action): a wall close in front still registers (the
commanded step is wrong after a collision), and the simulator drift report (explore / random agent, heading drift,
variants for before/after) on a known trajectory."""
from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.errors import ConfigError
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.geometry.se3 import make_pose
from iglnav_geo.odometry import OdometryConfig, Tracker

WIDE = Camera(160, 120, 46.0, 46.0, 79.5, 59.5)  # HFOV ~120 deg, the agent camera's field of view


@pytest.fixture(scope="module")
def bump_frames():
    """A flat wall 0.25 m ahead (the 10 cm source sampling leaves 80 points, fewer than the 150 to register), seen
    twice from one spot: the robot was commanded forward and collided (did not move)."""
    import open3d as o3d
    from tests.test_odometry import R_LOOK_X, _render

    wall = o3d.geometry.TriangleMesh.create_box(0.05, 20.0, 10.0)
    wall.translate((1.5, -10.0, -5.0))
    T = make_pose(R_LOOK_X, [1.25, 0.0, 1.0])
    return _render([wall], [T, T], cam=WIDE, noise=0.001)


def _cfg(dense: bool) -> OdometryConfig:
    cfg = OdometryConfig()
    cfg.kiss.pixel_stride = 1
    cfg.kiss.dense_fallback = dense
    return cfg


@pytest.mark.parametrize("method", ["kiss-icp", "combined"])
def test_a_close_wall_registers_with_the_dense_sampling(bump_frames, method):
    f0, f1 = bump_frames
    # the commanded motion 10 cm forward, the true motion none (a guess 25 cm ahead would put the camera in the
    # wall, where no registration converges: measured, dense or not)
    forward = make_pose(np.eye(3), [0.0, 0.0, 0.1])
    tr = Tracker(method, _cfg(False))
    tr.track(f0)
    T, h = tr.track(f1, forward)
    assert h.status == "lost" and "few_points" in h.reasons
    assert abs(T[2, 3] - 0.1) < 1e-6  # nothing to register: it coasted on the commanded step
    tr = Tracker(method, _cfg(True))
    tr.track(f0)
    T, h = tr.track(f1, forward)
    # the distance to the wall is observed (measured 0.0 cm forward); the wall leaves the sideways motion free, so
    # only the forward axis is bounded, with the health saying the geometry is weak
    assert abs(T[2, 3]) < 0.03, T[:3, 3]
    assert h.status != "lost" and "weak_geometry" in h.reasons
    assert len(tr.cpu_seconds) == 2 and all(s >= 0 for s in tr.cpu_seconds)


def test_drift_methods_and_variants():
    from iglnav_geo.pipelines.drift import parse_method

    m, cfg = parse_method("kiss-icp:nofallback")
    assert m == "kiss-icp" and not cfg.kiss.dense_fallback
    m, cfg = parse_method("slam")
    assert m == "slam" and cfg.kiss.dense_fallback
    for bad in ("orb", "kiss-icp:new"):
        with pytest.raises(ConfigError, match="drift methods"):
            parse_method(bad)


@pytest.mark.slow
def test_tracked_simulator_sequence_against_its_known_trajectory():
    """Random agent, apartment-0 (tuning scene), 320x240, HFOV 120 deg, 15-degree turns, LoCoBot-like actuation
    noise, 20 steps (1.37 m, one collision): the tracker seeded with the commanded motion ends within 2 % of the path
    and 1.5 deg of heading per metre of the true trajectory (measured 0.23 % and 0.82 deg/m; without the dense
    fallback 5.65 % / 1.43, dead reckoning 9.67 % / 1.88)."""
    from iglnav_geo.pipelines.drift import drift_report

    rep = drift_report("builtin:apartment-0", episodes=1, steps=20, seed=0,
                       methods=("kiss-icp", "kiss-icp:nofallback"))
    row = rep["per_episode"][0]
    dr, ki = row["dead_reckoning"], row["kiss-icp"]
    msg = {k: (row[k]["drift_per_m"], row[k]["heading_deg_per_m"]) for k in ("dead_reckoning", "kiss-icp",
                                                                          "kiss-icp:nofallback")}
    assert row["path_m"] > 0.5, msg
    assert ki["drift_per_m"] < 0.02 and ki["heading_deg_per_m"] < 1.5, msg
    assert ki["final_error_m"] < 0.5 * row["kiss-icp:nofallback"]["final_error_m"] < dr["final_error_m"], msg
    assert set(rep["summary"]["kiss-icp"]) >= {"drift_per_m_mean", "heading_deg_per_m_mean", "frames_lost",
                                               "cpu_seconds_per_frame_median"}
    with pytest.raises(ConfigError, match="drift agent"):
        drift_report("builtin:apartment-0", episodes=1, steps=2, agent="nope")

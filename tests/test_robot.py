"""Robot inputs without ground truth: ROS bags written with rosbags from real 7-Scenes frames and read back with
time synchronisation; the replay robot; the robot loop with the existing agents; the RealSense source's error."""
from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.errors import ConfigError, EpisodeError
from iglnav_geo.robot import ReplayRobot, Robot, SourceRobot
from tests.conftest import shared_path


@pytest.fixture(scope="module")
def kitchen():
    from iglnav_geo.data import open_dataset

    return open_dataset(shared_path("7scenes-redkitchen"))


@pytest.fixture(scope="module")
def frames12(kitchen):
    return list(kitchen[0:12])


@pytest.mark.shared_data
@pytest.mark.parametrize("ros,storage,enc", [(2, "sqlite3", "16UC1"), (2, "mcap", "32FC1"), (1, None, "16UC1")])
def test_bag_round_trip_with_time_sync(tmp_path, frames12, ros, storage, enc):
    import rosbags  # noqa: F401
    from iglnav_geo.robot.bag import BagSource, write_rgbd_bag

    path = tmp_path / ("k.bag" if ros == 1 else "k")
    # depth lags colour by 8 ms: still paired with its own colour image (frames are 33 ms apart)
    write_rgbd_bag(path, frames12, ros=ros, storage=storage or "sqlite3", depth_encoding=enc, depth_delay_s=0.008,
                   color_topic="/cam/rgb", depth_topic="/cam/depth", info_topic="/cam/info")
    with BagSource(path, color_topic="/cam/rgb", depth_topic="/cam/depth", info_topic="/cam/info") as src:
        got = list(src)
        assert src.stats["pairs"] == 12 and src.stats["unmatched_color"] == 0
    assert src.camera == frames12[0].camera
    assert len(got) == 12
    for a, b in zip(got, frames12):
        assert a.T_world_cam is None  # a robot has no ground truth
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_allclose(a.depth, b.depth, atol=1e-6 if enc == "32FC1" else 5e-4)
        assert a.meta["depth_stamp"] - a.timestamp == pytest.approx(0.008, abs=1e-6)
    ts = np.array([f.timestamp for f in got])
    np.testing.assert_allclose(np.diff(ts), np.diff([f.timestamp for f in frames12]), atol=1e-6)


@pytest.mark.shared_data
def test_bag_sync_drops_colour_without_close_depth(tmp_path, frames12):
    import rosbags  # noqa: F401
    from iglnav_geo.robot.bag import BagSource, write_rgbd_bag

    path = tmp_path / "late"
    # depth 50 ms late at 30 Hz: colour k+1 (33 ms later) is nearest to depth k (16.7 ms), colour 0 has none
    write_rgbd_bag(path, frames12[:6], depth_delay_s=0.05)
    src = BagSource(path)
    got = list(src)
    assert len(got) == 5 and src.stats["unmatched_color"] == 1
    assert [f.timestamp for f in got] == pytest.approx([f.timestamp + 1000.0 for f in frames12[1:6]])
    assert all(abs(f.meta["depth_stamp"] - f.timestamp + (0.05 - 1 / 30)) < 1e-6 or
               abs(f.meta["depth_stamp"] - (f.timestamp - 1 / 30 + 0.05)) < 1e-6 for f in got)
    tight = BagSource(path, max_dt=0.01)  # a tighter tolerance pairs nothing
    assert list(tight) == [] and tight.stats["unmatched_color"] == 6


@pytest.mark.shared_data
def test_bag_topic_errors(tmp_path, frames12):
    import rosbags  # noqa: F401
    from iglnav_geo.errors import DataError, FormatError
    from iglnav_geo.robot.bag import BagSource, write_rgbd_bag

    path = tmp_path / "b"
    write_rgbd_bag(path, frames12[:2])
    with pytest.raises(ConfigError, match="not in the bag"):
        BagSource(path, color_topic="/nope")
    with pytest.raises(DataError):
        BagSource(tmp_path / "missing")
    (tmp_path / "junk.bag").write_bytes(b"not a bag at all")
    with pytest.raises(FormatError):
        BagSource(tmp_path / "junk.bag")


@pytest.mark.shared_data
def test_odometry_on_a_bag_matches_the_dataset(tmp_path, kitchen):
    """The same recording through a bag (no poses) and through the dataset reader gives the same trajectory."""
    import rosbags  # noqa: F401
    from iglnav_geo.odometry import ate_rmse, run_odometry
    from iglnav_geo.robot.bag import BagSource, write_rgbd_bag

    frames = list(kitchen[0:30])
    write_rgbd_bag(tmp_path / "k", frames)
    from_bag = list(BagSource(tmp_path / "k"))
    a = run_odometry(from_bag, "kiss-icp")
    b = run_odometry(frames, "kiss-icp")
    np.testing.assert_allclose(a.poses, b.poses, atol=1e-6)
    assert ate_rmse(a.poses, kitchen[0:30].poses()) < 0.02


def test_replay_robot_plays_and_hides_poses(rng):
    from iglnav_geo.data.frame import RGBDFrame
    from iglnav_geo.geometry.camera import Camera

    cam = Camera(8, 6, 5.0, 5.0, 3.5, 2.5)
    frames = [RGBDFrame(rng.integers(0, 255, (6, 8, 3), dtype=np.uint8), np.ones((6, 8), np.float32), cam,
                        np.eye(4) * (1 + 0 * i), float(i), i) for i in range(3)]
    r = ReplayRobot(frames)
    assert isinstance(r, Robot)
    assert r.observe().T_world_cam is None and r.observe().index == 0
    r.act("move_forward")
    r.command_velocity(0.2, 0.0, 1.0)
    assert r.observe().index == 2 and r.done
    with pytest.raises(EpisodeError):
        r.act("turn_left")
    with pytest.raises(ConfigError):
        ReplayRobot(frames).act("jump")
    assert r.ground_truth().shape == (3, 4, 4)
    assert [c.get("action") for c in r.commands] == ["move_forward", None]


def test_source_robot_forwards_commands_and_ends():
    from iglnav_geo.data.frame import RGBDFrame
    from iglnav_geo.geometry.camera import Camera

    cam = Camera(4, 4, 3.0, 3.0, 1.5, 1.5)

    class Src:
        camera = cam
        closed = False

        def __iter__(self):
            for i in range(2):
                yield RGBDFrame(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32), cam, None, i, i)

        def close(self):
            self.closed = True

    sent = []
    src = Src()
    r = SourceRobot(src, send=sent.append)
    assert not r.done and r.observe().index == 0
    r.command_velocity(0.1, 0.2, 0.5)
    assert r.observe().index == 1 and r.done
    r.close()
    assert src.closed and sent == [{"v_mps": 0.1, "omega_rps": 0.2, "duration_s": 0.5}]


@pytest.mark.shared_data
def test_run_robot_loop_on_a_bag_with_the_random_agent(tmp_path, frames12):
    import rosbags  # noqa: F401
    from iglnav_geo.navigate.agents import EpisodeGoal, make_agent
    from iglnav_geo.odometry import ate_rmse
    from iglnav_geo.robot.bag import BagSource, write_rgbd_bag
    from iglnav_geo.robot.loop import run_robot
    from iglnav_geo.sim import get_protocol

    write_rgbd_bag(tmp_path / "b", frames12)
    robot = SourceRobot(BagSource(tmp_path / "b"))
    pr = get_protocol("nrns")
    goal = EpisodeGoal(rgb=frames12[-1].rgb, camera=frames12[-1].camera, protocol=pr)
    run = run_robot(robot, make_agent("random", pr, seed=1), goal, max_steps=50)
    assert run.steps == 11 and len(run.poses) == 12  # one action between consecutive frames, then the bag ends
    assert set(run.actions) <= {"move_forward", "turn_left", "turn_right"}
    assert len(robot.commands) == 11
    gt = np.stack([f.T_world_cam for f in frames12])
    assert ate_rmse(np.stack(run.poses), gt) < 0.01


def test_realsense_without_pyrealsense2_is_a_clear_error():
    try:
        import pyrealsense2  # noqa: F401
        pytest.skip("pyrealsense2 is installed here")
    except ImportError:
        pass
    from iglnav_geo.robot.realsense import RealSenseSource

    with pytest.raises(ConfigError, match="pyrealsense2 is not installed"):
        RealSenseSource()

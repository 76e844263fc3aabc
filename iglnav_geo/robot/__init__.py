"""Robots: the ``Robot`` protocol and the ``FrameSource`` protocol, a replay robot, a frame-source robot (ROS bags
through ``rosbags``, RealSense live through ``pyrealsense2``), the simulator as a robot, and the robot loop.

Light at import: rosbags and pyrealsense2 are imported when a source is opened.
"""
from iglnav_geo.robot.base import ACTIONS, FrameSource, ReplayRobot, Robot, SimRobot, SourceRobot  # noqa: F401


def __getattr__(name):  # lazy: the sources import rosbags / pyrealsense2
    import importlib

    where = {"BagSource": "bag", "write_rgbd_bag": "bag", "is_bag": "bag", "RealSenseSource": "realsense",
             "run_robot": "loop", "open_source": "loop", "drift_report": "loop"}
    if name in where:
        return getattr(importlib.import_module(f"iglnav_geo.robot.{where[name]}"), name)
    raise AttributeError(name)

"""Odometry: KISS-ICP on depth point clouds, Open3D RGB-D odometry, their combination, tracking health, ATE/RPE.

``run_odometry(frames, method="kiss-icp"|"open3d"|"combined") -> OdometryResult`` and ``ate_rmse`` / ``rpe``.
Importing this package is light: kiss_icp and open3d are imported when a method runs.
"""
from iglnav_geo.odometry.health import FrameHealth, HealthConfig, geometry_conditioning  # noqa: F401
from iglnav_geo.odometry.kiss import KissConfig  # noqa: F401
from iglnav_geo.odometry.rgbd import RgbdConfig  # noqa: F401
from iglnav_geo.odometry.run import METHODS, OdometryConfig, OdometryResult, Tracker, run_odometry  # noqa: F401
from iglnav_geo.odometry.traj_metrics import (  # noqa: F401
    align_trajectory,
    ate_errors,
    ate_rmse,
    path_length,
    rpe,
    rpe_errors,
    umeyama,
)

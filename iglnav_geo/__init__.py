"""iglnav_geo: image-goal navigation on an incremental 3D Gaussian map (IGL-Nav, classical-geometry variant).

Importing this package is light: numpy only. Heavy libraries (open3d, gtsam, pycolmap, kiss_icp, torch) are
imported inside the functions that use them.
"""
from __future__ import annotations

__version__ = "0.1.0"

from iglnav_geo.errors import (  # noqa: F401
    CameraError,
    ConfigError,
    DataError,
    EpisodeError,
    FormatError,
    IglnavError,
    PoseError,
    SceneError,
)
from iglnav_geo.geometry.camera import Camera  # noqa: F401
from iglnav_geo.data.frame import RGBDFrame  # noqa: F401

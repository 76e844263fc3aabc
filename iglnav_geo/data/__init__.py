"""RGB-D dataset readers (a registry with auto-detection), the frame type, trajectory and native-format writers.

``open_dataset(path, format=None, **opts) -> Dataset`` (lazy: ``len``, ``ds[i] -> RGBDFrame``, ``ds[a:b:s]``,
``camera``, ``format``, ``has_poses``, ``poses()``, ``timestamps()``). Formats: see ``known_formats()``.
Importing this package is light (numpy only); OpenCV is imported when an image is read.
"""
from iglnav_geo.data.frame import RGBDFrame  # noqa: F401
from iglnav_geo.data.base import (  # noqa: F401
    READERS,
    Dataset,
    FrameRecord,
    Reader,
    detect_format,
    get_reader,
    known_formats,
    open_dataset,
    register,
)
from iglnav_geo.data.poses import (  # noqa: F401
    interpolate_trajectory,
    load_pose_file,
    read_flat_matrices,
    read_matrix_file,
    read_open3d_log,
    read_tum_trajectory,
    write_open3d_log,
    write_tum_trajectory,
)
from iglnav_geo.data.images import read_color, read_depth, write_color, write_depth  # noqa: F401
from iglnav_geo.data.native import write_native  # noqa: F401
from iglnav_geo.data.tum import open_image_pair  # noqa: F401

"""RGB-D dataset readers (a registry with auto-detection), the frame type, trajectory and native-format writers."""
from iglnav_geo.data.frame import RGBDFrame  # noqa: F401

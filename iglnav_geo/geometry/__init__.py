"""Geometry core: SE(3)/SO(3) (numpy and torch), cameras, icosphere directions."""
from iglnav_geo.geometry.camera import Camera, focal_from_fov, fov_from_focal  # noqa: F401

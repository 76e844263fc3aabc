"""Geometry core: SE(3)/SO(3) (numpy and torch), cameras, icosphere directions.

numpy only here; the torch twin of :mod:`.se3` is imported explicitly: ``from iglnav_geo.geometry import se3_torch``,
and so are the numba pieces the CPU render kernels inline (``se3_numba``). Quaternion order is in every name:
``quat_xyzw`` (poses, TUM files) and ``quat_wxyz`` (Gaussians, the 3DGS PLY). SH constants: :mod:`.sh`.
``iglnav_geo.geometry.icosphere`` is the *module* (like ``se3``); the function is
``from iglnav_geo.geometry.icosphere import icosphere``.
"""
from iglnav_geo.geometry.camera import Camera, focal_from_fov, fov_from_focal  # noqa: F401
from iglnav_geo.geometry.icosphere import (  # noqa: F401
    direction_to_pitch_yaw,
    icosahedron,
    icosphere_edges,
    nearest_direction,
    num_vertices,
    pitch_yaw_from_rotation,
    pitch_yaw_to_direction,
    rotation_from_direction,
    rotation_from_pitch_yaw,
)
from iglnav_geo.geometry.se3 import (  # noqa: F401
    compose,
    hat,
    interpolate,
    interpolate_trajectory,
    look_at,
    inverse,
    make_pose,
    pose_error,
    pose_from_tum,
    pose_to_tum,
    quat_to_rot,
    rot_to_quat,
    rotation_angle,
    se3_exp,
    se3_log,
    so3_exp,
    so3_log,
    transform_points,
    validate_pose,
    vee,
)

__all__ = [
    "Camera", "focal_from_fov", "fov_from_focal",
    "icosahedron", "icosphere_edges", "nearest_direction", "num_vertices",
    "direction_to_pitch_yaw", "pitch_yaw_to_direction", "rotation_from_direction", "rotation_from_pitch_yaw",
    "pitch_yaw_from_rotation",
    "compose", "hat", "vee", "interpolate", "interpolate_trajectory", "look_at", "inverse", "make_pose", "pose_error",
    "pose_from_tum", "pose_to_tum", "quat_to_rot", "rot_to_quat", "rotation_angle", "se3_exp", "se3_log",
    "so3_exp", "so3_log", "transform_points", "validate_pose",
]

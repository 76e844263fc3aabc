"""The frame every reader, the simulator and robots hand to the rest of the system."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from iglnav_geo.errors import DataError, Hint
from iglnav_geo.geometry.camera import Camera


@dataclass
class RGBDFrame:
    """One RGB-D observation in the DESIGN conventions.

    rgb: ``(H, W, 3)`` uint8 RGB. depth: ``(H, W)`` float32 metres, 0 = invalid.
    T_world_cam: ``(4, 4)`` float64 camera-to-world (OpenCV camera axes, z-up world) or ``None`` when unknown.
    """

    rgb: np.ndarray
    depth: np.ndarray
    camera: Camera
    T_world_cam: Optional[np.ndarray] = None
    timestamp: float = 0.0
    index: int = 0
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        where = self.meta.get("source", f"frame {self.index}")
        if self.rgb.ndim != 3 or self.rgb.shape[2] != 3 or self.rgb.dtype != np.uint8:
            raise DataError(f"colour image has shape {self.rgb.shape} dtype {self.rgb.dtype}", where,
                            "HxWx3 uint8 RGB")
        if self.depth.ndim != 2:
            raise DataError(f"depth image has shape {self.depth.shape}", where, "HxW")
        if self.rgb.shape[:2] != self.depth.shape:
            raise DataError(f"colour is {self.rgb.shape[1]}x{self.rgb.shape[0]} but depth is "
                            f"{self.depth.shape[1]}x{self.depth.shape[0]}", where, "equal sizes")
        if self.depth.shape != self.camera.shape:
            raise DataError(f"image is {self.depth.shape[1]}x{self.depth.shape[0]} but the camera is "
                            f"{self.camera.width}x{self.camera.height}", where, "the camera's size")
        if self.depth.dtype != np.float32:
            self.depth = self.depth.astype(np.float32)
        if self.T_world_cam is not None:
            self.T_world_cam = np.asarray(self.T_world_cam, dtype=np.float64)
            if self.T_world_cam.shape != (4, 4):
                raise DataError(f"pose has shape {self.T_world_cam.shape}", where, "4x4")

    @property
    def has_pose(self) -> bool:
        return self.T_world_cam is not None

    def points_cam(self) -> tuple[np.ndarray, np.ndarray]:
        """Valid depth back-projected: ``(N, 3)`` camera-frame points and their ``(N, 3)`` uint8 colours."""
        valid = self.depth > 0
        pts = self.camera.backproject_depth(self.depth)[valid]
        return pts, self.rgb[valid]

    def points_world(self) -> tuple[np.ndarray, np.ndarray]:
        if self.T_world_cam is None:
            raise DataError("frame has no pose", f"frame {self.index}", "a pose", hint=Hint("poses", "kiss-icp"))
        pts, col = self.points_cam()
        T = self.T_world_cam
        return pts @ T[:3, :3].T + T[:3, 3], col

"""Open3D RGB-D odometry (frame to frame, photometric + geometric "hybrid" term): the peer of KISS-ICP, and the
fallback of the combined method where the depth geometry alone is weak (a flat wall with a poster on it)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.errors import ConfigError
from iglnav_geo.geometry.camera import Camera


@dataclass
class RgbdConfig(ConfigBase):
    """Open3D tensor RGB-D odometry settings (frame to frame)."""

    method: str = "hybrid"              # "hybrid" (intensity + point-to-plane), "intensity" or "point_to_plane"
    iterations: tuple = (10, 5, 3)      # iterations per pyramid level, coarse to fine (Open3D's default)
    depth_max: float = 4.0              # depth beyond this is ignored, metres (Kinect-class cameras: 4 m)
    depth_outlier_trunc: float = 0.07   # correspondences further apart than this are dropped, metres
    depth_huber_delta: float = 0.05     # Huber threshold of the depth residual, metres
    intensity_huber_delta: float = 0.1  # Huber threshold of the intensity residual (intensity in [0, 1])
    scale: float = 1.0                  # images resized by this factor first (1: as recorded, 0.5: 4x fewer pixels)
    min_fitness: float = 0.3            # fraction of pixels with a valid correspondence below which the frame is lost

    def validate(self) -> "RgbdConfig":
        if self.method not in ("hybrid", "intensity", "point_to_plane"):
            raise ConfigError(f"unknown RGB-D odometry method '{self.method}'", "method",
                              "hybrid, intensity or point_to_plane")
        if not (0 < self.scale <= 1):
            raise ConfigError(f"scale {self.scale}", "scale", "0 < scale <= 1")
        if not self.iterations or any(int(i) < 1 for i in self.iterations):
            raise ConfigError(f"iterations {self.iterations}", "iterations", "positive counts per level")
        return self


class RgbdOdometry:
    """``step(rgb, depth, init) -> (T_prev_cur, fitness, inlier_rmse)`` against the previous frame given."""

    def __init__(self, camera: Camera, config: Optional[RgbdConfig] = None):
        import open3d as o3d

        self.config = (config or RgbdConfig()).validate()
        self._o3d = o3d
        c = self.config
        self.camera = camera if c.scale == 1 else camera.resized(int(round(camera.width * c.scale)),
                                                                 int(round(camera.height * c.scale)))
        self._K = o3d.core.Tensor(self.camera.K, dtype=o3d.core.Dtype.Float64)
        odo = o3d.t.pipelines.odometry
        self._method = {"hybrid": odo.Method.Hybrid, "intensity": odo.Method.Intensity,
                        "point_to_plane": odo.Method.PointToPlane}[c.method]
        self._criteria = [odo.OdometryConvergenceCriteria(int(i)) for i in c.iterations]
        self._params = odo.OdometryLossParams(c.depth_outlier_trunc, c.depth_huber_delta, c.intensity_huber_delta)
        self._prev = None

    def _image(self, rgb: np.ndarray, depth: np.ndarray):
        o3d = self._o3d
        if self.config.scale != 1:
            import cv2

            size = (self.camera.width, self.camera.height)
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
        color = o3d.t.geometry.Image(np.ascontiguousarray(rgb.astype(np.float32) / 255.0))
        dep = o3d.t.geometry.Image(np.ascontiguousarray(depth.astype(np.float32)))
        return o3d.t.geometry.RGBDImage(color, dep)

    def reset(self) -> None:
        self._prev = None

    def step(self, rgb: np.ndarray, depth: np.ndarray, init: Optional[np.ndarray] = None,
             compute: bool = True) -> tuple[Optional[np.ndarray], float, float]:
        """Motion of this frame relative to the previous one, ``T_prev_cur`` (``None`` for the first frame, when
        Open3D fails, or when ``compute`` is false: then the frame only becomes the next reference), the fitness
        (fraction of valid correspondences) and the inlier RMSE (m)."""
        o3d = self._o3d
        prev, self._prev = self._prev, (rgb, depth)
        if prev is None or not compute:
            return None, 1.0, 0.0
        cur = self._image(rgb, depth)
        prev = self._image(*prev)
        init = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
        try:
            res = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
                cur, prev, self._K, o3d.core.Tensor(init), 1.0, self.config.depth_max, self._criteria,
                self._method, self._params)
        except RuntimeError:  # Open3D raises when a pyramid level has no valid correspondence
            return None, 0.0, float("inf")
        T = res.transformation.numpy().astype(np.float64)
        if not np.all(np.isfinite(T)):
            return None, 0.0, float("inf")
        return T, float(res.fitness), float(res.inlier_rmse)

"""Intel RealSense live RGB-D through ``pyrealsense2`` (optional extra ``iglnav_geo[realsense]``), behind the same
:class:`~iglnav_geo.robot.base.FrameSource` interface as a recorded bag.

Depth is aligned to the colour camera (``rs.align``), so the frame's camera is the colour stream's intrinsics.
It cannot be tested without a camera: the recorded-bag path (same interface) is what the tests cover.
"""
from __future__ import annotations

from typing import Iterator, Optional

import numpy as np

from iglnav_geo.data.frame import RGBDFrame
from iglnav_geo.errors import ConfigError, DataError
from iglnav_geo.geometry.camera import Camera


def _rs():
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise ConfigError("pyrealsense2 is not installed", "RealSense source",
                          "pip install 'iglnav_geo[realsense]' (and a connected RealSense camera)") from None
    return rs


class RealSenseSource:
    """Frames from a live RealSense: ``width x height`` at ``fps``; ``max_frames`` stops the stream (None: never)."""

    def __init__(self, width: int = 640, height: int = 480, fps: int = 30, serial: Optional[str] = None,
                 max_frames: Optional[int] = None, max_depth: float = 6.0, timeout_ms: int = 5000):
        rs = _rs()
        self._rs = rs
        self.max_frames = max_frames
        self.max_depth = max_depth
        self.timeout_ms = int(timeout_ms)
        self._pipe = rs.pipeline()
        cfg = rs.config()
        if serial:
            cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        try:
            profile = self._pipe.start(cfg)
        except RuntimeError as e:
            raise DataError(f"RealSense did not start ({e})", f"serial {serial or 'any'}",
                            f"a connected camera that streams {width}x{height} at {fps} Hz") from None
        self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())  # metres per unit
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.camera = Camera(intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy)
        self._align = rs.align(rs.stream.color)
        self._open = True

    def __iter__(self) -> Iterator[RGBDFrame]:
        n = 0
        while self._open and (self.max_frames is None or n < self.max_frames):
            try:
                fs = self._align.process(self._pipe.wait_for_frames(self.timeout_ms))
            except RuntimeError as e:
                raise DataError(f"RealSense stopped delivering frames ({e})", "RealSense source",
                                f"a frame within {self.timeout_ms} ms") from None
            c, d = fs.get_color_frame(), fs.get_depth_frame()
            if not c or not d:
                continue
            rgb = np.asanyarray(c.get_data()).copy()
            depth = np.asanyarray(d.get_data()).astype(np.float32) * self.depth_scale
            depth[depth > self.max_depth] = 0
            yield RGBDFrame(rgb=rgb, depth=depth, camera=self.camera, T_world_cam=None,
                            timestamp=1e-3 * float(c.get_timestamp()), index=n,
                            meta={"source": "realsense", "frame_number": int(c.get_frame_number())})
            n += 1

    def close(self) -> None:
        if self._open:
            self._open = False
            self._pipe.stop()

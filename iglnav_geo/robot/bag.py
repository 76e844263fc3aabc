"""ROS 1 / ROS 2 bags through ``rosbags``: a time-synchronised RGB-D :class:`FrameSource`, and a writer.

``BagSource(path, color_topic=..., depth_topic=..., info_topic=...)`` reads ``sensor_msgs/Image`` colour
(``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono8``) and depth (``16UC1``/``mono16`` in millimetres by default,
``32FC1`` in metres) plus ``sensor_msgs/CameraInfo``, pairs each colour image with the depth image nearest in header
time (within ``max_dt``; a depth image is used once), like ROS ``message_filters``' approximate-time policy, and
yields :class:`RGBDFrame` with ``T_world_cam=None``. Depth must be registered to the colour camera (RealSense
``aligned_depth_to_color``, Kinect/Azure ``depth_to_rgb``). Works on ROS 1 ``.bag`` files and ROS 2 bag folders
(sqlite3 or mcap).
"""
from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Iterator, Optional, Sequence, Union

import numpy as np

from iglnav_geo.data.frame import RGBDFrame
from iglnav_geo.errors import CameraError, ConfigError, DataError, FormatError, Hint
from iglnav_geo.geometry.camera import Camera

DEFAULT_TOPICS = {"color": "/camera/color/image_raw", "depth": "/camera/aligned_depth_to_color/image_raw",
                  "info": "/camera/color/camera_info"}


def is_bag(path: Union[str, Path]) -> bool:
    """A ROS 1 ``.bag`` file, a ROS 2 bag folder (``metadata.yaml``), or a ROS 2 ``.db3`` / ``.mcap`` file."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.suffix in (".bag", ".db3", ".mcap") and p.is_file()


def _stamp(msg) -> float:
    s = msg.header.stamp
    return float(s.sec) + 1e-9 * float(s.nanosec)


def decode_color(msg, where: str) -> np.ndarray:
    enc = msg.encoding.lower()
    ch = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}.get(enc)
    if ch is None:
        raise FormatError(f"colour encoding '{msg.encoding}'", where, "rgb8, bgr8, rgba8, bgra8 or mono8")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = np.asarray(msg.data, dtype=np.uint8)
    if buf.size < h * step or step < w * ch:
        raise DataError(f"colour image holds {buf.size} bytes for {w}x{h} step {step}", where,
                        f"height*step bytes with step >= {w * ch}")
    img = buf[:h * step].reshape(h, step)[:, :w * ch].reshape(h, w, ch)
    if enc == "mono8":
        return np.repeat(img, 3, axis=2)
    if enc.startswith("bgr"):
        img = img[..., 2::-1] if ch == 3 else img[..., [2, 1, 0]]
    return np.ascontiguousarray(img[..., :3])


def decode_depth(msg, where: str, depth_scale: float = 1000.0) -> np.ndarray:
    """-> float32 metres, 0 invalid. ``depth_scale``: units per metre of integer depth (16UC1: 1000 = mm)."""
    enc = msg.encoding.lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if enc in ("16uc1", "mono16"):
        dt, bpp = np.dtype(">u2" if msg.is_bigendian else "<u2"), 2
    elif enc == "32fc1":
        dt, bpp = np.dtype(">f4" if msg.is_bigendian else "<f4"), 4
    else:
        raise FormatError(f"depth encoding '{msg.encoding}'", where, "16UC1 / mono16 (mm) or 32FC1 (m)")
    buf = np.asarray(msg.data, dtype=np.uint8)
    if buf.size < h * step or step < w * bpp:
        raise DataError(f"depth image holds {buf.size} bytes for {w}x{h} step {step}", where,
                        f"height*step bytes with step >= {w * bpp}")
    rows = buf[:h * step].reshape(h, step)[:, :w * bpp]
    d = np.ascontiguousarray(rows).view(dt).reshape(h, w).astype(np.float32)
    if bpp == 2:
        d[d >= 65535] = 0
        d /= depth_scale
    d[~np.isfinite(d) | (d < 0)] = 0
    return d


def camera_from_info(msg, where: str) -> Camera:
    K = np.asarray(getattr(msg, "k", None) if hasattr(msg, "k") else msg.K, dtype=np.float64).reshape(3, 3)
    try:
        return Camera(int(msg.width), int(msg.height), K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    except (CameraError, ValueError, TypeError) as e:  # re-raise with where the data came from
        raise DataError(f"camera_info is unusable ({e})", where, "positive focal lengths and image size") from None


class BagSource:
    """Time-synchronised RGB-D frames from a ROS 1 / ROS 2 bag (see the module doc)."""

    def __init__(self, path: Union[str, Path], color_topic: str = DEFAULT_TOPICS["color"],
                 depth_topic: str = DEFAULT_TOPICS["depth"], info_topic: Optional[str] = DEFAULT_TOPICS["info"],
                 max_dt: float = 0.02, depth_scale: float = 1000.0, camera: Optional[Camera] = None,
                 max_depth: float = 20.0):
        from rosbags.highlevel import AnyReader

        self.path = Path(path)
        if not self.path.exists():
            raise DataError("bag not found", str(self.path), "a ROS 1 .bag file or a ROS 2 bag folder")
        if not max_dt > 0:
            raise ConfigError(f"max_dt {max_dt}", "bag time synchronisation", "a positive number of seconds")
        self.topics = {"color": color_topic, "depth": depth_topic, "info": info_topic}
        self.max_dt = float(max_dt)
        self.depth_scale = float(depth_scale)
        self.max_depth = max_depth
        p = self.path.parent if self.path.suffix in (".db3", ".mcap") else self.path
        try:
            self._reader = AnyReader([p])
            self._reader.open()
        except Exception as e:  # rosbags raises its own ReaderError / AnyReaderError family
            raise FormatError(f"cannot open the bag ({e})", str(self.path),
                              "a ROS 1 .bag file or a ROS 2 bag folder (metadata.yaml)") from None
        have = {c.topic: c.msgtype for c in self._reader.connections}
        for k, t in self.topics.items():
            if t is not None and t not in have:
                self._reader.close()
                raise ConfigError(f"{k} topic '{t}' is not in the bag", f"{k}_topic", f"one of {sorted(have)}",
                                  hint=Hint(f"{k}_topic"))
        self.camera = camera if camera is not None else self._read_camera()
        self.stats = {"color": 0, "depth": 0, "pairs": 0, "unmatched_color": 0}

    def _read_camera(self) -> Camera:
        t = self.topics["info"]
        if t is None:
            raise ConfigError("no camera_info topic and no camera given", "info_topic",
                              "a sensor_msgs/CameraInfo topic or a CAMERA JSON", hint=Hint("info_topic"))
        conns = [c for c in self._reader.connections if c.topic == t]
        for conn, _, raw in self._reader.messages(connections=conns):
            return camera_from_info(self._reader.deserialize(raw, conn.msgtype), f"{self.path} topic {t}")
        raise DataError(f"camera_info topic '{t}' holds no message", str(self.path), "at least one CameraInfo")

    def _frame(self, c, d, index: int) -> RGBDFrame:
        where = f"{self.path} {self.topics['color']} t={_stamp(c):.6f}"
        rgb = decode_color(c, where)
        depth = decode_depth(d, f"{self.path} {self.topics['depth']} t={_stamp(d):.6f}", self.depth_scale)
        if self.max_depth is not None:
            depth[depth > self.max_depth] = 0
        if depth.shape != rgb.shape[:2]:
            raise DataError(f"depth is {depth.shape[1]}x{depth.shape[0]} but colour is {rgb.shape[1]}x"
                            f"{rgb.shape[0]}", where, "depth registered to the colour image (same size)")
        return RGBDFrame(rgb=rgb, depth=depth, camera=self.camera, T_world_cam=None, timestamp=_stamp(c),
                         index=index, meta={"source": where, "depth_stamp": _stamp(d)})

    def __iter__(self) -> Iterator[RGBDFrame]:
        conns = [c for c in self._reader.connections if c.topic in (self.topics["color"], self.topics["depth"])]
        colors: deque = deque()
        depths: deque = deque()
        n = 0
        for conn, _, raw in self._reader.messages(connections=conns):
            msg = self._reader.deserialize(raw, conn.msgtype)
            if conn.topic == self.topics["color"]:
                colors.append((_stamp(msg), msg))
                self.stats["color"] += 1
            else:
                depths.append((_stamp(msg), msg))
                self.stats["depth"] += 1
            for c, d in self._match(colors, depths, final=False):
                yield self._frame(c, d, n)
                n += 1
        for c, d in self._match(colors, depths, final=True):
            yield self._frame(c, d, n)
            n += 1

    def _match(self, colors: deque, depths: deque, final: bool):
        """Pair the oldest colour with the nearest depth once no later depth can be nearer (or at the end)."""
        while colors:
            tc = colors[0][0]
            while len(depths) >= 2 and depths[1][0] <= tc:  # keep only the newest depth at or before tc
                depths.popleft()
            if not final and (not depths or depths[-1][0] < tc):
                return  # a nearer depth may still come
            best = None
            if depths:
                best = min(range(min(2, len(depths))), key=lambda j: abs(depths[j][0] - tc))
            c = colors.popleft()
            if best is not None and abs(depths[best][0] - tc) <= self.max_dt:
                d = depths[best]
                del depths[best]
                self.stats["pairs"] += 1
                yield c[1], d[1]
            else:
                self.stats["unmatched_color"] += 1

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> "BagSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_rgbd_bag(path: Union[str, Path], frames: Sequence[RGBDFrame], ros: int = 2, storage: str = "sqlite3",
                   color_topic: str = DEFAULT_TOPICS["color"], depth_topic: str = DEFAULT_TOPICS["depth"],
                   info_topic: str = DEFAULT_TOPICS["info"], depth_encoding: str = "16UC1",
                   depth_delay_s: float = 0.0, time_origin_s: float = 1000.0,
                   frame_id: str = "camera_color_optical_frame") -> Path:
    """Write frames as a ROS 1 (``ros=1``: one ``.bag`` file) or ROS 2 bag (a folder; ``storage`` sqlite3 or mcap)
    with colour (rgb8), depth (16UC1 mm or 32FC1 m) and camera_info topics. ``depth_delay_s``: depth stamps lag
    the colour ones by this much (to test synchronisation)."""
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if ros not in (1, 2):
        raise ConfigError(f"ROS version {ros}", "write_rgbd_bag", "1 or 2")
    if depth_encoding not in ("16UC1", "32FC1"):
        raise ConfigError(f"depth encoding {depth_encoding}", "write_rgbd_bag", "16UC1 or 32FC1")
    if path.exists():
        raise DataError("bag already exists", str(path), "a new path")
    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    T = store.types
    img_t, info_t = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo"
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Image, Info, Roi = T[img_t], T[info_t], T["sensor_msgs/msg/RegionOfInterest"]

    def header(t: float, seq: int):
        sec = int(np.floor(t))
        stamp = Time(sec=sec, nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)
        if ros == 1:
            return Header(seq=seq, stamp=stamp, frame_id=frame_id)
        return Header(stamp=stamp, frame_id=frame_id)

    def info(f: RGBDFrame, t: float, i: int):
        c = f.camera
        K = np.array([c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1], dtype=np.float64)
        P = np.array([c.fx, 0, c.cx, 0, 0, c.fy, c.cy, 0, 0, 0, 1, 0], dtype=np.float64)
        kw = dict(header=header(t, i), height=c.height, width=c.width, distortion_model="plumb_bob",
                  binning_x=0, binning_y=0, roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
        if ros == 1:
            return Info(D=np.zeros(5), K=K, R=np.eye(3).ravel(), P=P, **kw)
        return Info(d=np.zeros(5), k=K, r=np.eye(3).ravel(), p=P, **kw)

    def ser(msg, typ):
        return store.serialize_ros1(msg, typ) if ros == 1 else store.serialize_cdr(msg, typ)

    if ros == 1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}.get(storage)
        if plugin is None:
            raise ConfigError(f"storage '{storage}'", "write_rgbd_bag", "sqlite3 or mcap")
        writer = Writer(path, version=9, storage_plugin=plugin)
    with writer:
        cc = writer.add_connection(color_topic, img_t, typestore=store)
        dc = writer.add_connection(depth_topic, img_t, typestore=store)
        ic = writer.add_connection(info_topic, info_t, typestore=store)
        for i, f in enumerate(frames):
            t = time_origin_s + float(f.timestamp)
            h, w = f.depth.shape
            rgb = np.ascontiguousarray(f.rgb, dtype=np.uint8)
            col = Image(header=header(t, i), height=h, width=w, encoding="rgb8", is_bigendian=0, step=3 * w,
                        data=rgb.reshape(-1))
            if depth_encoding == "16UC1":
                d = np.clip(np.round(f.depth * 1000.0), 0, 65534).astype("<u2")
                step = 2 * w
            else:
                d = f.depth.astype("<f4")
                step = 4 * w
            dep = Image(header=header(t + depth_delay_s, i), height=h, width=w, encoding=depth_encoding,
                        is_bigendian=0, step=step, data=np.frombuffer(d.tobytes(), dtype=np.uint8))
            ns = int(round(t * 1e9))
            writer.write(ic, ns, ser(info(f, t, i), info_t))
            writer.write(cc, ns, ser(col, img_t))
            writer.write(dc, int(round((t + depth_delay_s) * 1e9)), ser(dep, img_t))
    return path

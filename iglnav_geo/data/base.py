"""The lazy :class:`Dataset`, the reader registry and :func:`open_dataset` (after kiss-icp's dataloaders).

A reader parses only file lists, intrinsics and pose files when a dataset is opened; images are read when a frame
is accessed. ``ds[i]`` is an :class:`RGBDFrame`, ``ds[a:b:s]`` a view with the same API.

Every reader converts its dataset's conventions at this boundary: depth float32 metres (0 invalid), rgb uint8 RGB,
``T_world_cam`` camera-to-world with OpenCV camera axes; the world is z-up where the dataset defines gravity,
otherwise the dataset's own world (``ds.meta["world"]`` says which).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterator, Optional, Sequence, Union

import numpy as np

from iglnav_geo.data.frame import RGBDFrame
from iglnav_geo.errors import DataError, FormatError, Hint
from iglnav_geo.geometry.camera import Camera

PathLike = Union[str, "os.PathLike[str]"]

DEFAULT_MAX_DEPTH = 20.0  # metres; depth beyond it is treated as invalid (0)


@dataclass(frozen=True)
class FrameRecord:
    """What a reader knows about one frame before reading its images."""

    color: Path
    depth: Path
    T_world_cam: Optional[np.ndarray] = None  # (4, 4) camera-to-world, OpenCV axes
    timestamp: float = 0.0
    index: int = 0  # the frame's number in its dataset (file number), kept by views
    meta: dict = field(default_factory=dict)


class Dataset:
    """A lazy RGB-D sequence: ``len(ds)``, ``ds[i] -> RGBDFrame``, ``ds[a:b:s] -> Dataset``, iteration.

    ``depth_scale``: stored depth units per metre (``metres = raw / depth_scale``). ``resize_color``: colour images
    whose size differs from the camera's are resized to it (ScanNet exports); otherwise a size mismatch is an error.
    ``undistorter``: the raw images carry lens distortion; every frame is undistorted on read (colour bilinear,
    depth nearest) into ``camera``, the undistorter's pinhole camera (:class:`~iglnav_geo.geometry.camera.Undistorter`,
    its remap tables computed once and shared by every view).
    """

    def __init__(self, path: PathLike, format: str, camera: Camera, records: Sequence[FrameRecord], *,
                 depth_scale: float, max_depth: Optional[float] = DEFAULT_MAX_DEPTH, resize_color: bool = False,
                 meta: Optional[dict] = None, undistorter=None):
        self.path = Path(path)
        self.undistorter = undistorter
        self.format = format
        self.camera = camera
        self._records = list(records)
        self.depth_scale = float(depth_scale)
        self.max_depth = max_depth
        self.resize_color = resize_color
        self.meta = dict(meta or {})

    # ------------------------------------------------------------------ sequence protocol
    def __len__(self) -> int:
        return len(self._records)

    def __getitem__(self, key: Union[int, slice]):
        if isinstance(key, slice):
            return self._view(self._records[key])
        if isinstance(key, (int, np.integer)):
            n = len(self._records)
            i = int(key) + n if key < 0 else int(key)
            if not 0 <= i < n:
                raise IndexError(f"frame {key} out of range for a dataset of {n} frames")
            return self.load(self._records[i])
        raise TypeError(f"dataset indices must be int or slice, not {type(key).__name__}")

    def __iter__(self) -> Iterator[RGBDFrame]:
        for r in self._records:
            yield self.load(r)

    def __repr__(self) -> str:
        return (f"Dataset(format={self.format!r}, path='{self.path}', frames={len(self)}, "
                f"camera={self.camera.width}x{self.camera.height} fx={self.camera.fx:g}, poses={self.has_poses})")

    def _view(self, records: Sequence[FrameRecord]) -> "Dataset":
        return Dataset(self.path, self.format, self.camera, records, depth_scale=self.depth_scale,
                       max_depth=self.max_depth, resize_color=self.resize_color, meta=self.meta,
                       undistorter=self.undistorter)

    def select(self, indices: Sequence[int]) -> "Dataset":
        """A view of the frames at the given positions."""
        return self._view([self._records[int(i)] for i in indices])

    # ------------------------------------------------------------------ metadata
    @property
    def records(self) -> list[FrameRecord]:
        return list(self._records)

    @property
    def has_poses(self) -> bool:
        return bool(self._records) and all(r.T_world_cam is not None for r in self._records)

    def poses(self) -> Optional[np.ndarray]:
        """``(N, 4, 4)`` camera-to-world poses, or ``None`` when any frame has none."""
        if not self.has_poses:
            return None
        return np.stack([r.T_world_cam for r in self._records]).astype(np.float64)

    def timestamps(self) -> np.ndarray:
        """``(N,)`` seconds (dataset clocks where recorded, else frame number / the nominal frame rate)."""
        return np.array([r.timestamp for r in self._records], dtype=np.float64)

    def indices(self) -> np.ndarray:
        return np.array([r.index for r in self._records], dtype=np.int64)

    def frame_numbers(self) -> np.ndarray:
        """``(N,)`` the dataset's own frame numbers: the file numbers where the reader records them
        (``meta["frame_id"]``) and they are unique, else the positions (:meth:`indices`)."""
        ids = [r.meta.get("frame_id") for r in self._records]
        if ids and all(isinstance(i, (int, np.integer)) for i in ids) and len(set(ids)) == len(ids):
            return np.array(ids, dtype=np.int64)
        return self.indices()

    def by_number(self, sl: slice) -> "Dataset":
        """The frames whose own number (:meth:`frame_numbers`) is in ``range(start, stop, step)``: a number with no
        frame (a gap) selects nothing, the next frame never takes its place. Negative bounds count positions from
        the end, as in Python."""
        if any(v is not None and v < 0 for v in (sl.start, sl.stop)):
            return self[sl]
        nums = self.frame_numbers()
        start, step = sl.start or 0, sl.step or 1
        keep = (nums >= start) & ((nums - start) % step == 0)
        if sl.stop is not None:
            keep &= nums < sl.stop
        return self.select(np.flatnonzero(keep))

    def gaps(self) -> list[list[int]]:
        """``[[first, last], ...]`` runs of frame numbers absent between the first and the last frame."""
        nums = np.unique(self.frame_numbers())
        return [[int(a) + 1, int(b) - 1] for a, b in zip(nums[:-1], nums[1:]) if b - a > 1]

    # ------------------------------------------------------------------ frames
    def load(self, rec: FrameRecord) -> RGBDFrame:
        from iglnav_geo.data.images import read_color, read_depth

        depth = read_depth(rec.depth, self.depth_scale, self.max_depth)
        cam = self.camera if self.undistorter is None else self.undistorter.raw
        if depth.shape != cam.shape:
            raise DataError(f"depth image is {depth.shape[1]}x{depth.shape[0]} but the camera is "
                            f"{cam.width}x{cam.height}", str(rec.depth), "every depth image at the camera's size")
        rgb = read_color(rec.color, size=(cam.width, cam.height) if self.resize_color else None)
        if rgb.shape[:2] != depth.shape:
            raise DataError(f"colour image is {rgb.shape[1]}x{rgb.shape[0]} but its depth image is "
                            f"{depth.shape[1]}x{depth.shape[0]}", str(rec.color),
                            f"colour and depth of the same size ({rec.depth.name})")
        if self.undistorter is not None:
            rgb, depth, cam = self.undistorter.rgb(rgb), self.undistorter.depth(depth), self.camera
        meta = {"source": str(rec.color), "color_path": str(rec.color), "depth_path": str(rec.depth),
                "format": self.format, **self.meta.get("frame_meta", {}), **rec.meta}
        return RGBDFrame(rgb=rgb, depth=depth, camera=cam, T_world_cam=rec.T_world_cam, timestamp=rec.timestamp,
                         index=rec.index, meta=meta)

    def check(self, progress: Optional[Callable] = None) -> int:
        """Read every frame (raising :class:`DataError` at the first bad one); returns the number checked."""
        it = self._records if progress is None else progress(self._records)
        n = 0
        for r in it:
            self.load(r)
            n += 1
        return n

    def info(self) -> dict:
        """A JSON-able summary (what the ``info`` command prints as JSON)."""
        ts = self.timestamps()
        d = {
            "format": self.format,
            "path": str(self.path),
            "frames": len(self),
            "camera": self.camera.to_dict(),
            "poses": self.has_poses,
            "depth_scale": self.depth_scale,
            "max_depth": self.max_depth,
            "timestamps": [float(ts.min()), float(ts.max())] if ts.size else None,
            "world": self.meta.get("world", "dataset"),
        }
        nums = self.frame_numbers()
        if nums.size:
            d["frame_numbers"] = [int(nums.min()), int(nums.max())]
            d["gaps"] = self.gaps()
        d["lens"] = self.meta.get("lens") or (self.undistorter.describe() if self.undistorter is not None
                                              else {"model": "pinhole (no lens distortion applied)"})
        for k in ("intrinsics", "notes", "association", "time_offset"):
            if k in self.meta:
                d[k] = self.meta[k]
        return d


# ---------------------------------------------------------------------------------------------------- registry
@dataclass(frozen=True)
class Reader:
    """A dataset format: ``detect(path) -> bool`` and ``open(path, **opts) -> Dataset``."""

    name: str
    expects: str  # what the folder holds, for error messages and docs
    detect: Callable[[Path], bool]
    open: Callable[..., Dataset]
    aliases: tuple[str, ...] = ()
    priority: int = 50  # detection order: lower first (generic layouts such as redwood's go last)


READERS: dict[str, Reader] = {}


def register(reader: Reader) -> Reader:
    READERS[reader.name] = reader
    return reader


def known_formats() -> str:
    _load_readers()
    return "; ".join(f"{r.name} ({r.expects})" for r in sorted(READERS.values(), key=lambda r: r.priority))


READER_MODULES = ("native", "sevenscenes", "tum", "replica", "scannet", "redwood")  # detection order


def _load_readers() -> None:
    # importing the modules registers them (they are light: numpy and the standard library)
    import importlib

    for m in READER_MODULES:
        importlib.import_module(f"iglnav_geo.data.{m}")


def get_reader(format: str) -> Reader:
    _load_readers()
    key = format.lower()
    for r in READERS.values():
        if key == r.name or key in r.aliases:
            return r
    raise FormatError(f"unknown dataset format '{format}'", "format", f"one of {', '.join(READERS)}",
                      hint=Hint("format"))


def detect_format(path: PathLike) -> Optional[str]:
    _load_readers()
    p = Path(path)
    for r in sorted(READERS.values(), key=lambda r: r.priority):
        try:
            if r.detect(p):
                return r.name
        except OSError:
            continue
    return None


def open_dataset(path: PathLike, format: Optional[str] = None, **opts) -> Dataset:
    """Open an RGB-D dataset folder, auto-detecting its format (or using ``format``).

    Options every reader takes: ``max_depth`` (metres, default 20; ``None`` keeps all). Reader-specific options are
    documented in each reader module.
    """
    p = Path(path)
    if not p.exists():
        raise DataError("dataset not found", str(p), "an existing dataset folder")
    if format is not None:
        r = get_reader(format)
        if not r.detect(p):
            what = "folder" if p.is_dir() else "file"
            raise FormatError(f"{what} is not a '{r.name}' dataset", str(p), r.expects)
        return r.open(p, **opts)
    name = detect_format(p)
    if name is None:
        what = "folder" if p.is_dir() else "file"
        raise FormatError(f"unrecognised dataset {what}", str(p), f"one of the formats: {known_formats()}")
    return READERS[name].open(p, **opts)


# ---------------------------------------------------------------------------------------------------- helpers
def first_existing(*paths: Path) -> Optional[Path]:
    for p in paths:
        if p is not None and p.is_file():
            return p
    return None


def camera_for_images(K: np.ndarray, depth_path: Path, where: str) -> Camera:
    """A :class:`Camera` from a 3x3 K and the size of the first depth image."""
    from iglnav_geo.data.images import image_size
    from iglnav_geo.errors import CameraError

    w, h = image_size(depth_path, "depth image")
    try:
        return Camera.from_K(K, w, h)
    except CameraError as e:
        raise CameraError(e.what, f"{where} {e.where}", e.expected) from None


def read_K_file(path: Path) -> np.ndarray:
    """A 3x3 (or 4x4, top-left used) intrinsic matrix text file -> ``(3, 3)``; errors name file and line."""
    from iglnav_geo.errors import CameraError

    exp = "a 3x3 intrinsic matrix (3 lines of 3 numbers, or 4x4)"
    if not path.is_file():
        raise DataError("intrinsics file not found", str(path), exp)
    rows = []
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        s = line.split("#", 1)[0].replace(",", " ").split()
        if not s:
            continue
        try:
            rows.append((n, [float(x) for x in s]))
        except ValueError:
            raise CameraError("intrinsics hold a non-number", f"{path} line {n}", exp) from None
    if len(rows) not in (3, 4) or any(len(r) != len(rows) for _, r in rows):
        where = f"{path} line {rows[-1][0]}" if rows else str(path)
        raise CameraError(f"intrinsics have {len(rows)} rows of {[len(r) for _, r in rows]} values", where, exp)
    K = np.array([r for _, r in rows])[:3, :3]
    for name, (i, j) in {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}.items():
        v = K[i, j]
        if not np.isfinite(v) or (name in ("fx", "fy") and v <= 0):
            raise CameraError(f"intrinsic {name} is {v:g}", f"{path} line {rows[i][0]}",
                              "finite intrinsics with fx, fy > 0")
    return K


def gravity_alignment(gravity: np.ndarray) -> np.ndarray:
    """A 4x4 rotation ``T_new_old`` that maps the direction ``gravity`` (in the old world) onto ``-z``."""
    from iglnav_geo.geometry import se3

    g = np.asarray(gravity, dtype=np.float64)
    g = g / np.linalg.norm(g)
    target = np.array([0.0, 0.0, -1.0])
    axis = np.cross(g, target)
    s, c = np.linalg.norm(axis), float(g @ target)
    if s < 1e-12:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        R = se3.so3_exp(axis / s * np.arctan2(s, c))
    return se3.make_pose(R, np.zeros(3))


def with_pose(rec: FrameRecord, T: Optional[np.ndarray]) -> FrameRecord:
    return replace(rec, T_world_cam=T)

"""Pinhole camera intrinsics in the OpenCV convention (x right, y down, z forward; pixel centres at integers), and
the lens distortion readers remove at read time (:class:`Distortion`, :class:`Undistorter`)."""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Union

import numpy as np

from iglnav_geo.errors import CameraError, DataError


MAX_SIDE = 16384          # pixels: the largest width or height a camera file may give
MAX_PIXELS = 40_000_000   # pixels in all (8K UHD is 33 Mpx); a render holds ~20 bytes per pixel of outputs alone


@dataclass(frozen=True)
class Camera:
    """Intrinsics ``(width, height, fx, fy, cx, cy)`` in pixels.

    A goal camera may differ from the agent camera in every field. Validation happens at construction:
    a NaN, zero or negative focal length or size raises :class:`CameraError`.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool):
                if isinstance(v, (float, np.floating)) and float(v).is_integer():
                    object.__setattr__(self, name, int(v))
                else:
                    raise CameraError(f"camera {name} is {v!r}", f"field '{name}'", "a positive integer")
            if getattr(self, name) <= 0:
                raise CameraError(f"camera {name} is {v!r}", f"field '{name}'", "a positive integer")
            object.__setattr__(self, name, int(getattr(self, name)))
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            try:
                fv = float(v)
            except (TypeError, ValueError):
                raise CameraError(f"camera {name} is {v!r}", f"field '{name}'", "a finite number") from None
            if not math.isfinite(fv):
                raise CameraError(f"camera {name} is {v!r}", f"field '{name}'", "a finite number")
            if name in ("fx", "fy") and fv <= 0:
                raise CameraError(f"camera {name} is {fv}", f"field '{name}'", "a focal length > 0 pixels")
            object.__setattr__(self, name, fv)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_hfov(cls, width: int, height: int, hfov: float, vfov: float | None = None) -> "Camera":
        """Centred camera with horizontal field of view ``hfov`` (radians); square pixels unless ``vfov`` given."""
        if not (0.0 < hfov < math.pi):
            raise CameraError(f"hfov {math.degrees(hfov):.3g} deg", "hfov", "0 < hfov < 180 deg")
        fx = focal_from_fov(width, hfov)
        fy = fx if vfov is None else focal_from_fov(height, vfov)
        return cls(width, height, fx, fy, (width - 1) / 2.0, (height - 1) / 2.0)

    @classmethod
    def from_K(cls, K: np.ndarray, width: int, height: int) -> "Camera":
        K = np.asarray(K, dtype=np.float64)
        return cls(width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])

    @classmethod
    def from_dict(cls, d: dict, where: str = "camera") -> "Camera":
        """A CAMERA object ``{"width", "height", "fx", "fy", "cx", "cy"}``: JSON numbers (a string such as
        ``"585"`` is refused, the key named), each side at most :data:`MAX_SIDE` pixels and at most
        :data:`MAX_PIXELS` pixels in all (a render allocates several float buffers per pixel)."""
        missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy") if k not in d]
        if missing:
            raise CameraError(f"camera is missing {', '.join(missing)}", where,
                              'keys "width", "height", "fx", "fy", "cx", "cy"')
        for k in ("width", "height", "fx", "fy", "cx", "cy"):
            v = d[k]
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise CameraError(f"camera {k} is {v!r} ({type(v).__name__})", f"{where} field '{k}'",
                                  "a JSON number, not a string" if isinstance(v, str) else "a JSON number")
        try:
            cam = cls(d["width"], d["height"], d["fx"], d["fy"], d["cx"], d["cy"])
        except CameraError as e:
            raise CameraError(e.what, f"{where} {e.where}", e.expected) from None
        for k in ("width", "height"):
            if getattr(cam, k) > MAX_SIDE:
                raise CameraError(f"camera {k} is {getattr(cam, k)} px", f"{where} field '{k}'",
                                  f"at most {MAX_SIDE} px a side")
        if cam.width * cam.height > MAX_PIXELS:
            raise CameraError(f"camera is {cam.width}x{cam.height} = {cam.width * cam.height / 1e6:.0f} Mpx", where,
                              f"at most {MAX_PIXELS / 1e6:.0f} Mpx (e.g. 8K UHD 7680x4320)")
        return cam

    @classmethod
    def from_json(cls, path: Union[str, Path]) -> "Camera":
        """Read a camera file: the CLI's CAMERA JSON ``{"width", "height", "fx", "fy", "cx", "cy"}``, a Replica /
        NICE-SLAM ``cam_params.json`` (``{"camera": {"w", "h", "fx", "fy", "cx", "cy", ...}}``) or an Open3D
        ``PinholeCameraIntrinsic`` JSON (``{"width", "height", "intrinsic_matrix": [9, column-major]}``).
        Lens distortion coefficients (see :class:`Distortion`) that are all zero are accepted; non-zero ones are a
        :class:`CameraError` (this is a pinhole camera; :func:`read_camera` returns both)."""
        from iglnav_geo.io_utils import read_json

        path = Path(path)
        d = read_json(path, "camera file", "a JSON file with width, height, fx, fy, cx, cy")
        dist = Distortion.from_dict(d, str(path)) if isinstance(d, dict) else None
        if dist is not None and not dist.is_zero:
            raise CameraError("camera file carries lens distortion", str(path),
                              "a pinhole camera here (a dataset's camera.json with distortion is undistorted by its "
                              "reader; undistort a photo first)")
        return cls._from_json_dict(d, path)

    @classmethod
    def _from_json_dict(cls, d, path: Path) -> "Camera":
        if not isinstance(d, dict):
            raise DataError("camera file does not hold an object", str(path), "a JSON object")
        if "intrinsic_matrix" in d:  # Open3D
            m = d["intrinsic_matrix"]
            if (not isinstance(m, list) or len(m) != 9
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in m)):
                raise CameraError("intrinsic_matrix is not 9 numbers", f"{path} field 'intrinsic_matrix'",
                                  "an Open3D camera JSON: 9 numbers, column-major")
            K = np.array(m, dtype=np.float64).reshape(3, 3).T
            d = {"width": d.get("width"), "height": d.get("height"), "fx": K[0, 0], "fy": K[1, 1],
                 "cx": K[0, 2], "cy": K[1, 2]}
        elif isinstance(d.get("camera"), dict) or {"w", "h"} <= set(d):  # Replica / NICE-SLAM cam_params.json
            c = d["camera"] if isinstance(d.get("camera"), dict) else d
            d = {"width": c.get("w"), "height": c.get("h"), **{k: c.get(k) for k in ("fx", "fy", "cx", "cy")}}
            d = {k: v for k, v in d.items() if v is not None}
        return cls.from_dict(d, where=str(path))

    def to_dict(self) -> dict:
        return asdict(self)

    def to_json(self, path: Union[str, Path]) -> None:
        from iglnav_geo.io_utils import atomic_write_text

        atomic_write_text(path, json.dumps(self.to_dict(), indent=2))

    # ------------------------------------------------------------------ properties
    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)``, as an image array's shape."""
        return (self.height, self.width)

    @property
    def hfov(self) -> float:
        """Horizontal field of view in radians (edge to edge of the image)."""
        return fov_from_focal(self.width, self.fx)

    @property
    def vfov(self) -> float:
        return fov_from_focal(self.height, self.fy)

    def scaled(self, sx: float, sy: float | None = None) -> "Camera":
        """The same camera at an image resized by ``sx`` (and ``sy``); pixel centres stay at integers."""
        sy = sx if sy is None else sy
        w = int(round(self.width * sx))
        h = int(round(self.height * sy))
        return self.resized(w, h)

    def resized(self, width: int, height: int) -> "Camera":
        """The same camera at an image resized to ``width`` x ``height``."""
        sx = width / self.width
        sy = height / self.height
        return Camera(width, height, self.fx * sx, self.fy * sy,
                      (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)

    # ------------------------------------------------------------------ projection
    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points ``(N, 3)`` in the camera frame -> pixels ``(N, 2)`` (u, v) and depth ``(N,)`` (z)."""
        p = np.asarray(points_cam, dtype=np.float64)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * p[..., 0] / z + self.cx
            v = self.fy * p[..., 1] / z + self.cy
        return np.stack([u, v], axis=-1), z

    def backproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels ``(N, 2)`` with depth (z, metres) ``(N,)`` -> points ``(N, 3)`` in the camera frame."""
        uv = np.asarray(uv, dtype=np.float64)
        z = np.asarray(depth, dtype=np.float64)
        x = (uv[..., 0] - self.cx) / self.fx * z
        y = (uv[..., 1] - self.cy) / self.fy * z
        return np.stack([x, y, z], axis=-1)

    def pixel_grid(self) -> np.ndarray:
        """``(H, W, 2)`` float64 pixel coordinates (u, v) of every pixel centre."""
        v, u = np.mgrid[0:self.height, 0:self.width].astype(np.float64)
        return np.stack([u, v], axis=-1)

    def rays(self) -> np.ndarray:
        """``(H, W, 3)`` camera-frame rays with z = 1 through every pixel centre."""
        g = self.pixel_grid()
        return np.stack([(g[..., 0] - self.cx) / self.fx, (g[..., 1] - self.cy) / self.fy,
                         np.ones(self.shape)], axis=-1)

    def backproject_depth(self, depth: np.ndarray) -> np.ndarray:
        """Depth image ``(H, W)`` (metres, 0 invalid) -> ``(H, W, 3)`` camera-frame points (z = depth)."""
        depth = np.asarray(depth)
        if depth.shape != self.shape:
            raise CameraError(f"depth image is {depth.shape[1::-1]}", "backproject_depth",
                              f"{self.width}x{self.height} to match the camera")
        return self.rays() * depth[..., None].astype(np.float64)

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Mask of pixel coordinates inside the image (pixel centres at integers, edges at -0.5 and W-0.5)."""
        uv = np.asarray(uv)
        return ((uv[..., 0] >= -0.5 + margin) & (uv[..., 0] < self.width - 0.5 - margin)
                & (uv[..., 1] >= -0.5 + margin) & (uv[..., 1] < self.height - 0.5 - margin))


def focal_from_fov(size: int, fov: float) -> float:
    """Focal length in pixels for an image ``size`` pixels across with field of view ``fov`` (radians)."""
    return size / (2.0 * math.tan(fov / 2.0))


def fov_from_focal(size: int, focal: float) -> float:
    return 2.0 * math.atan(size / (2.0 * focal))


# ---------------------------------------------------------------------------------------------------- lens distortion
DISTORTION_KEYS = ("k1", "k2", "p1", "p2", "k3")


@dataclass(frozen=True)
class Distortion:
    """OpenCV radial-tangential ("plumb bob") lens distortion ``k1 k2 p1 p2 k3`` of a raw camera.

    Only readers hold one: they undistort frames once, at read time (:class:`Undistorter`), and every stage after
    them sees a pinhole :class:`Camera`. In a CAMERA JSON the coefficients are either a list
    ``"distortion": [k1, k2, p1, p2, k3]`` (OpenCV's order; 4 values mean ``k3 = 0``) or the named keys
    ``"k1" "k2" "p1" "p2" "k3"`` (missing named keys are 0).
    """

    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    @property
    def coefficients(self) -> np.ndarray:
        """``(5,)`` float64 in OpenCV's order ``k1 k2 p1 p2 k3``."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3], dtype=np.float64)

    @property
    def is_zero(self) -> bool:
        return not np.any(self.coefficients)

    def to_list(self) -> list:
        return self.coefficients.tolist()

    @classmethod
    def from_sequence(cls, values, where: str = "distortion") -> "Distortion":
        vals = list(values) if isinstance(values, (list, tuple, np.ndarray)) else None
        if vals is None or len(vals) not in (4, 5) or not all(
                isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
                and math.isfinite(float(v)) for v in vals):
            raise CameraError(f"distortion is {values!r}", where, "4 or 5 finite numbers k1 k2 p1 p2 [k3] (OpenCV)")
        vals = [float(v) for v in vals] + [0.0] * (5 - len(vals))
        return cls(*vals)

    @classmethod
    def from_dict(cls, d: dict, where: str = "camera") -> "Distortion | None":
        """The distortion a CAMERA object carries (see the class docstring), or ``None`` when it names none."""
        if "distortion" in d:
            if any(k in d for k in DISTORTION_KEYS):
                raise CameraError("camera gives both a distortion list and named coefficients", where,
                                  'either "distortion": [k1, k2, p1, p2, k3] or the keys k1 k2 p1 p2 k3')
            return cls.from_sequence(d["distortion"], f"{where} field 'distortion'")
        if not any(k in d for k in DISTORTION_KEYS):
            return None
        vals = []
        for k in DISTORTION_KEYS:
            v = d.get(k, 0.0)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise CameraError(f"camera {k} is {v!r}", f"{where} field '{k}'", "a finite JSON number")
            vals.append(float(v))
        return cls(*vals)


def read_camera(path: Union[str, Path]) -> "tuple[Camera, Distortion | None]":
    """A camera file (any layout :meth:`Camera.from_json` reads) and the lens distortion it carries (``None``
    when it names none). Readers use this; :meth:`Camera.from_json` is for pinhole cameras."""
    from iglnav_geo.io_utils import read_json

    path = Path(path)
    d = read_json(path, "camera file", "a JSON file with width, height, fx, fy, cx, cy")
    dist = Distortion.from_dict(d, str(path)) if isinstance(d, dict) else None
    return Camera._from_json_dict(d, path), dist


class Undistorter:
    """Undistorts the frames of one raw camera into a pinhole camera; the remap tables are computed once.

    ``new_camera``: ``"no_border"`` (default) picks the pinhole camera whose every pixel sees inside the raw image
    (OpenCV ``getOptimalNewCameraMatrix`` with ``alpha=0``: the focal grows a little, so no black border and no
    depth-less rim); ``"same"`` keeps the raw intrinsics (the corners then fall outside the raw image: black colour,
    no depth). Colour is sampled bilinearly; depth by the nearest raw pixel, so no depth is invented across a
    depth edge.
    """

    def __init__(self, raw: Camera, distortion: Distortion, new_camera: str = "no_border"):
        import cv2

        if new_camera not in ("no_border", "same"):
            raise CameraError(f"new camera '{new_camera}'", "new_camera", "no_border | same")
        self.raw, self.distortion, self.new_camera = raw, distortion, new_camera
        size = (raw.width, raw.height)
        D = distortion.coefficients
        if new_camera == "same":
            K = raw.K
        else:
            K, _ = cv2.getOptimalNewCameraMatrix(raw.K, D, size, 0.0, size)
        self.camera = Camera.from_K(K, raw.width, raw.height)
        self.map_x, self.map_y = cv2.initUndistortRectifyMap(raw.K, D, None, self.camera.K, size, cv2.CV_32FC1)
        ix, iy = np.rint(self.map_x).astype(np.int64), np.rint(self.map_y).astype(np.int64)
        self._inside = (ix >= 0) & (ix < raw.width) & (iy >= 0) & (iy < raw.height)
        self._flat = (np.clip(iy, 0, raw.height - 1) * raw.width + np.clip(ix, 0, raw.width - 1)).astype(np.int64)

    def rgb(self, image: np.ndarray) -> np.ndarray:
        import cv2

        return cv2.remap(image, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    def depth(self, depth: np.ndarray) -> np.ndarray:
        depth = np.asarray(depth)
        out = depth.reshape(-1)[self._flat]
        out[~self._inside] = 0
        return out

    def describe(self) -> dict:
        """What ``info`` reports: the raw model and the pinhole camera the frames are in."""
        return {"model": "opencv radial-tangential (k1 k2 p1 p2 k3), undistorted at read time",
                "coefficients": self.distortion.to_list(), "raw_camera": self.raw.to_dict(),
                "new_camera": self.new_camera, "camera": self.camera.to_dict()}

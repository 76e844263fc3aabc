"""The colour camera of an RGB-D sensor relative to its depth camera, and the registration of colour and depth.

A :class:`ColourCalibration` holds both cameras' intrinsics and ``T_colour_depth`` (``p_colour = R p_depth + t``,
camera frames, OpenCV axes, metres). The colour camera's pose is ``T_world_colour = T_world_depth @
inv(T_colour_depth)``.

File format (JSON, as ``7scenes-redkitchen-pgt/colour-calibration.json``)::

    {"depth_camera":  {"width": 640, "height": 480, "fx": 585.0, "fy": 585.0, "cx": 320.0, "cy": 240.0},
     "colour_camera": {"width": 640, "height": 480, "fx": 525.5, "fy": 525.5, "cx": 320.0, "cy": 240.0},
     "depth_to_colour": {"rotation_vector_deg": [rx, ry, rz], "translation_m": [tx, ty, tz]}}

(``"rotation": [[3x3]]`` may stand for ``rotation_vector_deg``; ``"color_camera"`` for ``"colour_camera"``.)
A missing key, a non-rotation, a focal <= 0 or a size that does not match the images is a :class:`DataError`
naming the key.

Registration models (:func:`register_frame`):
  - ``"colour_to_depth"``: every depth pixel's 3D point is projected into the colour image and its colour sampled
    (bilinear); occlusion: a z-buffer of the depth points seen from the colour camera marks the pixels whose point
    is hidden there (another surface nearer the colour camera), and their depth is dropped (0: no colour was
    observed for them). Camera, depth and pose stay the depth camera's.
  - ``"depth_to_colour"``: every depth pixel's 3D point is splatted into the colour camera with a z-buffer (the
    nearest wins, one-pixel holes filled from their neighbours); the frame becomes the colour camera's: its image,
    its intrinsics (525.5 on 7-Scenes) and its pose. Colour-image borders outside the depth camera's narrower view
    have no depth (0).
  - ``"none"``: colour and depth paired pixel by pixel at the depth camera's intrinsics (the raw files).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from iglnav_geo.errors import DataError
from iglnav_geo.geometry.camera import Camera

REGISTRATIONS = ("colour_to_depth", "depth_to_colour", "none")
CALIBRATION_NAME = "colour-calibration.json"

# 7-Scenes Kinect v1, measured on redkitchen seq-01 (the shared data's colour-calibration.json)
SEVENSCENES = {
    "what": "built-in 7-Scenes Kinect v1 colour calibration (redkitchen seq-01)",
    "depth_camera": {"width": 640, "height": 480, "fx": 585.0, "fy": 585.0, "cx": 320.0, "cy": 240.0},
    "colour_camera": {"width": 640, "height": 480, "fx": 525.5, "fy": 525.5, "cx": 320.0, "cy": 240.0},
    "depth_to_colour": {"rotation_vector_deg": [0.355, 0.010, 0.447], "translation_m": [-0.0244, 0.0038, 0.0]},
}


@dataclass(frozen=True)
class ColourCalibration:
    depth_camera: Camera
    colour_camera: Camera
    T_colour_depth: np.ndarray          # (4, 4): p_colour = R p_depth + t
    source: str = "built-in 7-Scenes"

    @property
    def T_depth_colour(self) -> np.ndarray:
        from iglnav_geo.geometry import se3

        return se3.inverse(self.T_colour_depth)

    def colour_pose(self, T_world_depth: np.ndarray) -> np.ndarray:
        """``T_world_colour = T_world_depth @ inv(T_colour_depth)``."""
        return np.asarray(T_world_depth, np.float64) @ self.T_depth_colour

    def depth_pose(self, T_world_colour: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`colour_pose`."""
        return np.asarray(T_world_colour, np.float64) @ self.T_colour_depth

    def to_dict(self) -> dict:
        from iglnav_geo.geometry import se3

        R, t = self.T_colour_depth[:3, :3], self.T_colour_depth[:3, 3]
        return {"source": self.source, "depth_camera": self.depth_camera.to_dict(),
                "colour_camera": self.colour_camera.to_dict(),
                "depth_to_colour": {"rotation_vector_deg": np.degrees(se3.so3_log(R)).tolist(),
                                    "translation_m": t.tolist()}}

    def check_size(self, width: int, height: int, where: str) -> None:
        for key, cam in (("depth_camera", self.depth_camera), ("colour_camera", self.colour_camera)):
            if (cam.width, cam.height) != (width, height):
                raise DataError(f"calibration {key} is {cam.width}x{cam.height} but the images are {width}x{height}",
                                f"{self.source} key {key}", "a calibration for images of this size")


def sevenscenes_default() -> ColourCalibration:
    return calibration_from_dict(SEVENSCENES, "built-in 7-Scenes")


def calibration_from_dict(d: dict, where: str) -> ColourCalibration:
    """Parse the JSON layout of the module docstring; errors name the key."""
    from iglnav_geo.geometry import se3

    if not isinstance(d, dict):
        raise DataError("calibration is not a JSON object", where, "an object with depth_camera, colour_camera, "
                        "depth_to_colour")
    cams = {}
    for key, alt in (("depth_camera", None), ("colour_camera", "color_camera")):
        c = d.get(key, d.get(alt) if alt else None)
        if not isinstance(c, dict):
            raise DataError(f"calibration key {key} missing", where, f"{key}: {{width, height, fx, fy, cx, cy}}")
        vals = {}
        for k in ("width", "height", "fx", "fy", "cx", "cy"):
            v = c.get(k)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise DataError(f"calibration key {key}.{k} is {'missing' if v is None else repr(v)}", where,
                                "a finite number")
            vals[k] = v
        for k in ("fx", "fy", "width", "height"):
            if vals[k] <= 0:
                raise DataError(f"calibration key {key}.{k} is {vals[k]!r}", where, "> 0")
        cams[key] = Camera(int(vals["width"]), int(vals["height"]), float(vals["fx"]), float(vals["fy"]),
                           float(vals["cx"]), float(vals["cy"]))
    e = d.get("depth_to_colour")
    if not isinstance(e, dict):
        raise DataError("calibration key depth_to_colour missing", where,
                        "depth_to_colour: {rotation_vector_deg | rotation, translation_m}")
    t = _vector(e.get("translation_m"), 3, "depth_to_colour.translation_m", where)
    if "rotation" in e:
        R = np.asarray(_vector(e["rotation"], 9, "depth_to_colour.rotation", where)).reshape(3, 3)
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0.999:
            raise DataError("calibration key depth_to_colour.rotation is not a rotation", where,
                            "an orthonormal 3x3 matrix with determinant +1")
    else:
        rv = _vector(e.get("rotation_vector_deg"), 3, "depth_to_colour.rotation_vector_deg", where)
        R = se3.so3_exp(np.radians(rv))
    return ColourCalibration(cams["depth_camera"], cams["colour_camera"], se3.make_pose(R, t), where)


def _vector(v, n: int, key: str, where: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        a = None
    if v is None or a is None or a.size != n or not np.all(np.isfinite(a)):
        raise DataError(f"calibration key {key} is {'missing' if v is None else repr(v)}", where,
                        f"{n} finite numbers")
    return a


def load_calibration(path) -> ColourCalibration:
    from iglnav_geo.io_utils import read_json

    return calibration_from_dict(read_json(path, "calibration file", "a colour-calibration JSON file"), str(path))


def companion_dirs(path: Path) -> list[Path]:
    """Where files that belong to a dataset folder may lie: the folder, its parent, and sibling ``*-pgt`` folders
    whose name (without ``-pgt``) starts the folder's name (``7scenes-redkitchen-pgt`` for ``7scenes-redkitchen``
    and ``7scenes-redkitchen-300-499``)."""
    path = Path(path)
    out = [path, path.parent]
    if path.parent.is_dir():
        for d in sorted(path.parent.glob("*-pgt")):
            if d.is_dir() and path.name.startswith(d.name[:-4]):
                out.append(d)
    return out


def find_calibration(path: Path) -> Optional[Path]:
    for d in companion_dirs(path):
        p = d / CALIBRATION_NAME
        if p.is_file():
            return p
    return None


# ---------------------------------------------------------------------------------------------------- registration
def _points(depth: np.ndarray, cam: Camera, T_colour_depth: np.ndarray):
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    P = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], 1)
    Pc = P @ T_colour_depth[:3, :3].T + T_colour_depth[:3, 3]
    return v, u, Pc


def _zbuffer(uc: np.ndarray, vc: np.ndarray, zc: np.ndarray, w: int, h: int) -> np.ndarray:
    """Nearest-pixel splat with a z-buffer: ``(h, w)`` float32 depth, 0 where nothing lands."""
    ui, vi = np.rint(uc).astype(np.int64), np.rint(vc).astype(np.int64)
    ok = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h) & (zc > 0)
    ui, vi, zc = ui[ok], vi[ok], zc[ok]
    order = np.argsort(-zc, kind="stable")            # far first: the nearest is written last and wins
    Z = np.zeros((h, w), np.float32)
    Z[vi[order], ui[order]] = zc[order]
    return Z


def _fill_holes(Z: np.ndarray, rel: float = 0.03) -> np.ndarray:
    """Fill one-pixel holes of a splatted depth map: an empty pixel whose 3x3 neighbours (>= 5 valid) agree within
    ``rel`` takes their median-nearest value (the minimum, so a hole on an edge stays on the near side)."""
    import cv2

    big = np.where(Z > 0, Z, np.float32(1e6))
    mn = cv2.erode(big, np.ones((3, 3), np.uint8))
    mx = cv2.dilate(Z, np.ones((3, 3), np.uint8))
    cnt = cv2.filter2D((Z > 0).astype(np.float32), -1, np.ones((3, 3), np.float32), borderType=cv2.BORDER_CONSTANT)
    fill = (Z == 0) & (cnt >= 5) & (mx - mn < rel * mn)
    out = Z.copy()
    out[fill] = mn[fill]
    return out


def colour_to_depth(rgb: np.ndarray, depth: np.ndarray, calib: ColourCalibration,
                    occlusion_tol: float = 0.02) -> tuple[np.ndarray, np.ndarray, dict]:
    """Colour sampled into the depth camera (see the module docstring). Returns ``(rgb, depth, info)``: the
    registered rgb at the depth camera, the depth with colour-occluded pixels dropped, and counts. Pixels without
    valid depth sample the colour at the median scene depth (they make no Gaussian; kept for display)."""
    import cv2

    dc, cc = calib.depth_camera, calib.colour_camera
    h, w = depth.shape
    v, u, Pc = _points(depth, dc, calib.T_colour_depth)
    z = Pc[:, 2]
    uc = cc.fx * Pc[:, 0] / z + cc.cx
    vc = cc.fy * Pc[:, 1] / z + cc.cy
    # occlusion: the z-buffer of all depth points seen from the colour camera
    Zc = _zbuffer(uc, vc, z, cc.width, cc.height)
    ui = np.clip(np.rint(uc).astype(np.int64), 0, cc.width - 1)
    vi = np.clip(np.rint(vc).astype(np.int64), 0, cc.height - 1)
    inside = (uc >= -0.5) & (uc <= cc.width - 0.5) & (vc >= -0.5) & (vc <= cc.height - 0.5)
    zb = Zc[vi, ui]
    occluded = inside & (zb > 0) & (z > zb * (1 + occlusion_tol) + 0.005)
    # maps for every depth pixel: valid ones at their own depth, the rest on a plane at the median depth
    z_fill = float(np.median(depth[depth > 0])) if len(z) else 2.0
    zz = np.where(depth > 0, depth, z_fill).astype(np.float64)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    P = np.stack([(uu - dc.cx) / dc.fx * zz, (vv - dc.cy) / dc.fy * zz, zz], -1)
    R, t = calib.T_colour_depth[:3, :3], calib.T_colour_depth[:3, 3]
    Q = P @ R.T + t
    mapx = (cc.fx * Q[..., 0] / Q[..., 2] + cc.cx).astype(np.float32)
    mapy = (cc.fy * Q[..., 1] / Q[..., 2] + cc.cy).astype(np.float32)
    out = cv2.remap(rgb, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    d_out = depth.copy()
    d_out[v[occluded], u[occluded]] = 0
    d_out[v[~inside], u[~inside]] = 0
    return out, d_out, {"occluded_pixels": int(occluded.sum()), "outside_colour_view": int((~inside).sum())}


def depth_to_colour(depth: np.ndarray, calib: ColourCalibration) -> tuple[np.ndarray, dict]:
    """Depth splatted into the colour camera with a z-buffer (see the module docstring) -> ``(depth, info)``."""
    cc = calib.colour_camera
    v, u, Pc = _points(depth, calib.depth_camera, calib.T_colour_depth)
    z = Pc[:, 2]
    uc = cc.fx * Pc[:, 0] / z + cc.cx
    vc = cc.fy * Pc[:, 1] / z + cc.cy
    Z = _fill_holes(_zbuffer(uc, vc, z, cc.width, cc.height))
    return Z, {"colour_pixels_with_depth": int((Z > 0).sum())}


def register_frame(rgb: np.ndarray, depth: np.ndarray, T_world_depth: Optional[np.ndarray],
                   calib: ColourCalibration, model: str):
    """``(rgb, depth, camera, T_world_cam, info)`` of one frame in one camera, by ``model`` (see the docstring)."""
    if model == "colour_to_depth":
        out, d, info = colour_to_depth(rgb, depth, calib)
        return out, d, calib.depth_camera, T_world_depth, info
    if model == "depth_to_colour":
        d, info = depth_to_colour(depth, calib)
        T = None if T_world_depth is None else calib.colour_pose(T_world_depth)
        return rgb, d, calib.colour_camera, T, info
    if model == "none":
        return rgb, depth, calib.depth_camera, T_world_depth, {}
    raise DataError(f"unknown registration '{model}'", "registration", " | ".join(REGISTRATIONS))


# ---------------------------------------------------------------------------------------------------- measurement
def edge_distance(rgb: np.ndarray, depth: np.ndarray, jump: float = 0.05, min_depth_px: int = 200,
                  canny: tuple = (30, 90)) -> float:
    """Median distance (pixels) from the depth image's discontinuities (a relative jump > ``jump`` between
    neighbours, on the near side) to the nearest colour edge (Canny with thresholds ``canny`` on the blurred grey
    image).
    NaN when the depth image has fewer than ``min_depth_px`` edge pixels."""
    import cv2

    e = depth_edges(depth, jump)
    if e.sum() < min_depth_px:
        return float("nan")
    grey = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), (5, 5), 1.2)
    edges = cv2.Canny(grey, canny[0], canny[1])
    if not edges.any():
        return float("nan")
    dist = cv2.distanceTransform((edges == 0).astype(np.uint8), cv2.DIST_L2, 5)
    return float(np.median(dist[e]))


def depth_edges(depth: np.ndarray, jump: float = 0.05) -> np.ndarray:
    """``(H, W)`` bool: depth discontinuities (a relative jump > ``jump`` between 4-neighbours), on the near side."""
    d = depth.astype(np.float32)
    valid = d > 0
    e = np.zeros(d.shape, bool)
    for dy, dx in ((0, 1), (1, 0)):
        a = d[: d.shape[0] - dy, : d.shape[1] - dx]
        b = d[dy:, dx:]
        ok = valid[: d.shape[0] - dy, : d.shape[1] - dx] & valid[dy:, dx:]
        j = ok & (np.abs(a - b) > jump * np.minimum(a, b))
        e[: d.shape[0] - dy, : d.shape[1] - dx] |= j & (a < b)
        e[dy:, dx:] |= j & (b < a)
    return e


def colour_edge_distance_map(rgb: np.ndarray, canny: tuple = (30, 90)) -> np.ndarray:
    """``(H, W)`` float32: distance (pixels) to the nearest Canny edge of the blurred grey image."""
    import cv2

    grey = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), (5, 5), 1.2)
    edges = cv2.Canny(grey, canny[0], canny[1])
    return cv2.distanceTransform((edges == 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def reprojected_edge_distances(src, dst, jump: float = 0.05, border: int = 0) -> np.ndarray:
    """Distances (pixels) from ``src``'s depth edges, projected into ``dst`` with both frames' poses and cameras,
    to ``dst``'s nearest colour edge: how well depth, colour, intrinsics, lens model and poses agree across two
    frames (``src``, ``dst``: :class:`RGBDFrame` with poses). Points landing within ``border`` pixels of ``dst``'s
    edge or behind it are left out. Returns ``(N,)`` float32 (empty when no edge point lands in ``dst``)."""
    e = depth_edges(src.depth, jump)
    v, u = np.nonzero(e)
    P = src.camera.backproject(np.stack([u, v], 1).astype(np.float64), src.depth[v, u])
    T = np.linalg.inv(dst.T_world_cam) @ src.T_world_cam
    Q = P @ T[:3, :3].T + T[:3, 3]
    uv, z = dst.camera.project(Q)
    ok = (z > 0) & dst.camera.in_image(uv, margin=float(border))
    uv = np.rint(uv[ok]).astype(np.int64)
    uv[:, 0] = np.clip(uv[:, 0], 0, dst.camera.width - 1)
    uv[:, 1] = np.clip(uv[:, 1], 0, dst.camera.height - 1)
    return colour_edge_distance_map(dst.rgb)[uv[:, 1], uv[:, 0]]


def matched_reprojection_errors(src, dst, ratio: float = 0.7, max_error: float = 30.0,
                                n_features: int = 2000) -> np.ndarray:
    """Reprojection errors (pixels) of ``src``'s depth at its SIFT keypoints, carried into ``dst`` with both
    frames' poses and cameras, against the keypoints they match in ``dst`` (Lowe ratio ``ratio``); errors above
    ``max_error`` (wrong matches) are left out. Measures how well depth, colour, lens model, timing and poses agree
    across two frames. ``(N,)`` float64."""
    import cv2

    sift = cv2.SIFT_create(n_features)
    ka, da = sift.detectAndCompute(cv2.cvtColor(src.rgb, cv2.COLOR_RGB2GRAY), None)
    kb, db = sift.detectAndCompute(cv2.cvtColor(dst.rgb, cv2.COLOR_RGB2GRAY), None)
    if da is None or db is None or len(ka) < 2 or len(kb) < 2:
        return np.zeros(0)
    mm = [m for m, n in cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2) if m.distance < ratio * n.distance]
    if not mm:
        return np.zeros(0)
    pa = np.float64([ka[m.queryIdx].pt for m in mm])
    pb = np.float64([kb[m.trainIdx].pt for m in mm])
    ia = np.rint(pa).astype(np.int64)
    z = src.depth[np.clip(ia[:, 1], 0, src.camera.height - 1), np.clip(ia[:, 0], 0, src.camera.width - 1)]
    ok = z > 0
    P = src.camera.backproject(pa[ok], z[ok])
    T = np.linalg.inv(dst.T_world_cam) @ src.T_world_cam
    uv, zz = dst.camera.project(P @ T[:3, :3].T + T[:3, 3])
    e = np.linalg.norm(uv - pb[ok], axis=1)
    return e[(zz > 0) & (e <= max_error)]

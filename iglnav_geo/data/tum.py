"""TUM RGB-D sequences (format ``tum``) and single colour/depth image pairs (:func:`open_image_pair`).

Layout: ``rgb.txt`` and ``depth.txt`` ("timestamp filename" per line, ``#`` comments) naming ``rgb/*.png|jpg`` and
``depth/*.png`` (uint16, metres = value / 5000), optional ``groundtruth.txt`` (TUM trajectory of the colour
camera's optical centre, camera-to-world, OpenCV axes, in the motion-capture world: the dataset's world is kept,
it is not gravity-aligned).

Association: each depth image is paired with the nearest colour image within ``max_difference`` seconds (default
0.02 s, TUM's ``associate.py`` default), one-to-one, closest pairs first (as ``associate.py``). The sensor driver
registers depth to colour pixel by pixel, so a frame is the colour camera.

Timing: colour, depth and ground truth are not simultaneous (colour and depth 0-20 ms apart, motion capture at
100 Hz). A frame's timestamp is its COLOUR timestamp (``frame.meta["depth_timestamp"]`` keeps the depth one) and its
pose is the ground truth interpolated there (slerp of the rotation, linear in the translation), since the ground
truth is the colour camera's; ``time_offset`` (seconds, default 0) is added to the colour timestamp before the
interpolation, for a sequence whose clocks are known to be offset (TUM's own tools align by timestamp only).
Interpolation needs the time inside the ground truth's range and the bracketing samples at most ``max_gt_gap``
seconds apart; frames without ground truth are dropped when ``only_with_poses=True`` (default when
``groundtruth.txt`` exists; ``ds.meta["dropped_frames"]`` counts them).

Intrinsics: ``camera.json`` (CAMERA JSON) in the folder if present, else TUM's published colour calibration for
freiburg1/2/3 chosen by the folder name, else the ROS default 525/525/319.5/239.5 (``ds.meta["intrinsics"]``).

Lens distortion: the TUM images are NOT undistorted. ``distortion`` (OpenCV ``k1 k2 p1 p2 k3``: a list of 4-5
numbers, a :class:`~iglnav_geo.geometry.camera.Distortion`, or ``"none"`` for a pinhole camera) overrides the
default, which is the coefficients of ``camera.json`` (``"distortion": [k1, k2, p1, p2, k3]`` or the named keys
``k1 k2 p1 p2 k3``; see :class:`~iglnav_geo.geometry.camera.Distortion`) when it holds any, else TUM's published
ones for freiburg1/2 (freiburg3's images are already undistorted: zeros) when the folder name says which camera.
Frames are undistorted once, at read time (colour bilinear, depth nearest raw pixel: no depth invented across
edges), into the pinhole camera whose every pixel sees inside the raw image (``new_camera="no_border"``, OpenCV
``getOptimalNewCameraMatrix`` alpha 0: freiburg1 becomes fx 546.8, fy 543.1, cx 320.1, cy 251.9), or the raw
intrinsics with ``new_camera="same"`` (black, depth-less corners). ``ds.camera`` and every frame's camera are that
pinhole camera; ``ds.meta["lens"]`` and ``iglnav info`` say which model is in force.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from iglnav_geo.data.base import DEFAULT_MAX_DEPTH, Dataset, FrameRecord, Reader, camera_for_images, register
from iglnav_geo.data.poses import interpolate_trajectory, read_tum_trajectory
from iglnav_geo.errors import CameraError, ConfigError, DataError
from iglnav_geo.geometry.camera import Camera, Distortion

NAME = "tum"
EXPECTS = "rgb.txt + depth.txt (timestamp filename) naming rgb/ and depth/ PNGs (depth/5000) [+ groundtruth.txt]"
DEPTH_SCALE = 5000.0
# TUM's published colour intrinsics (https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats)
TUM_INTRINSICS = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3),
    "freiburg2": (520.9, 521.0, 325.1, 249.7),
    "freiburg3": (535.4, 539.2, 320.1, 247.6),
}
DEFAULT_INTRINSICS = (525.0, 525.0, 319.5, 239.5)
# TUM's published distortion (same page), OpenCV order k1 k2 p1 p2 k3; freiburg3's images are already undistorted
TUM_DISTORTION = {
    "freiburg1": (0.2624, -0.9531, -0.0054, 0.0026, 1.1633),
    "freiburg2": (0.2312, -0.7849, -0.0033, -0.0001, 0.9172),
    "freiburg3": (0.0, 0.0, 0.0, 0.0, 0.0),
}
ASSOCIATION_MAX_DIFFERENCE = 0.02  # seconds: TUM associate.py's default


def detect(path: Path) -> bool:
    return path.is_dir() and (path / "rgb.txt").is_file() and (path / "depth.txt").is_file()


def read_file_list(path: Path) -> list[tuple[float, str, int]]:
    """``timestamp filename`` lines -> ``[(t, filename, line_number)]``."""
    if not path.is_file():
        raise DataError("file list not found", str(path), "'timestamp filename' per line")
    out = []
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        s = line.split("#", 1)[0].replace(",", " ").split()
        if not s:
            continue
        if len(s) < 2:
            raise DataError(f"file list line has {len(s)} field", f"{path} line {n}", "'timestamp filename'")
        try:
            t = float(s[0])
        except ValueError:
            raise DataError(f"timestamp '{s[0]}' is not a number", f"{path} line {n}", "'timestamp filename'") from None
        out.append((t, s[1], n))
    return out


def associate(t_a: np.ndarray, t_b: np.ndarray, max_difference: float = 0.02) -> list[tuple[int, int]]:
    """One-to-one pairs ``(i, j)`` with ``|t_a[i] - t_b[j]| <= max_difference``, closest first; sorted by ``i``."""
    t_a, t_b = np.asarray(t_a, dtype=np.float64), np.asarray(t_b, dtype=np.float64)
    order = np.argsort(t_b, kind="stable")
    tb = t_b[order]
    cand = []
    for i, t in enumerate(t_a):  # only neighbours within the window can pair: search them in the sorted list
        lo, hi = np.searchsorted(tb, t - max_difference, "left"), np.searchsorted(tb, t + max_difference, "right")
        for k in range(lo, hi):
            cand.append((abs(t - tb[k]), i, int(order[k])))
    cand.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in cand:
        if i not in used_a and j not in used_b:
            used_a.add(i), used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def _intrinsics(path: Path) -> tuple[Optional[Camera], tuple, str, Optional[Distortion], str]:
    """``(camera or None, K, source, distortion or None, distortion source)`` of a TUM folder."""
    from iglnav_geo.geometry.camera import read_camera

    cam_json = path / "camera.json"
    if cam_json.is_file():
        cam, dist = read_camera(cam_json)
        return cam, (), str(cam_json), dist, (str(cam_json) if dist is not None else "none (camera.json has none)")
    name = path.resolve().name.lower()
    for key, K in TUM_INTRINSICS.items():
        if key in name:
            return None, K, f"TUM {key} colour calibration", Distortion(*TUM_DISTORTION[key]), \
                f"TUM {key} published coefficients"
    return None, DEFAULT_INTRINSICS, "default 525/525/319.5/239.5 (no camera.json, unknown freiburg camera)", \
        None, "none (no camera.json, unknown freiburg camera)"


def _distortion_option(value) -> Optional[Distortion]:
    if isinstance(value, Distortion):
        return value
    if isinstance(value, str):
        if value.lower() in ("none", "pinhole", "off"):
            return Distortion()
        try:
            value = [float(v) for v in value.replace(",", " ").split()]
        except ValueError:
            raise ConfigError(f"distortion '{value}'", "distortion",
                              "none | 4-5 numbers k1 k2 p1 p2 [k3] (OpenCV)") from None
    try:
        return Distortion.from_sequence(value, "distortion")
    except CameraError as e:
        raise ConfigError(e.what, "distortion", e.expected) from None


def open(path: Path, max_depth: Optional[float] = DEFAULT_MAX_DEPTH,
         max_difference: float = ASSOCIATION_MAX_DIFFERENCE, max_gt_gap: float = 0.1,
         only_with_poses: Optional[bool] = None, distortion=None, new_camera: str = "no_border",
         time_offset: float = 0.0) -> Dataset:
    path = Path(path)
    if not (isinstance(time_offset, (int, float)) and np.isfinite(time_offset) and abs(time_offset) <= 1.0):
        raise ConfigError(f"time offset {time_offset!r}", "time_offset", "seconds, |offset| <= 1")
    if new_camera not in ("no_border", "same"):
        raise ConfigError(f"new camera '{new_camera}'", "new_camera", "no_border | same")
    rgb = read_file_list(path / "rgb.txt")
    dep = read_file_list(path / "depth.txt")
    if not dep:
        raise DataError("depth list is empty", str(path / "depth.txt"), "'timestamp filename' lines")
    pairs = associate(np.array([t for t, _, _ in dep]), np.array([t for t, _, _ in rgb]), max_difference)
    if not pairs:
        raise DataError(f"no colour image within {max_difference} s of any depth image", str(path / "rgb.txt"),
                        "colour and depth timestamps that can be associated")
    records = []
    for i, j in pairs:
        dfile, cfile = path / dep[i][1], path / rgb[j][1]
        for f, lst, n in ((dfile, "depth.txt", dep[i][2]), (cfile, "rgb.txt", rgb[j][2])):
            if not f.is_file():
                raise DataError("image not found", f"{f} (named in {path / lst} line {n})", "an existing image file")
        records.append(FrameRecord(cfile, dfile, None, rgb[j][0], len(records),
                                   meta={"rgb_timestamp": rgb[j][0], "depth_timestamp": dep[i][0]}))
    dt = np.array([r.meta["rgb_timestamp"] - r.meta["depth_timestamp"] for r in records])
    meta: dict = {"world": "dataset (TUM motion-capture world, not gravity-aligned)", "associated": len(records),
                  "depth_images": len(dep), "colour_images": len(rgb),
                  "association": {"max_difference_s": float(max_difference),
                                  "colour_minus_depth_s": {"median": float(np.median(dt)),
                                                           "max_abs": float(np.abs(dt).max())},
                                  "frame_timestamp": "colour",
                                  "pose_time": "colour timestamp + time_offset"},
                  "time_offset": float(time_offset)}
    gt = path / "groundtruth.txt"
    if gt.is_file():
        t_gt, P_gt = read_tum_trajectory(gt)
        P, ok = interpolate_trajectory([r.timestamp + time_offset for r in records], t_gt, P_gt, max_gap=max_gt_gap)
        only = True if only_with_poses is None else only_with_poses
        new = []
        for r, T, v in zip(records, P, ok):
            if v or not only:
                new.append(FrameRecord(r.color, r.depth, T if v else None, r.timestamp, len(new), r.meta))
        meta["dropped_frames"] = len(records) - len(new)
        records = new
        if not records:
            raise DataError("no frame lies inside the ground-truth time range", str(gt),
                            "ground truth covering the colour timestamps")
    cam, K, src, dist, dist_src = _intrinsics(path)
    meta["intrinsics"] = src
    if cam is None:
        fx, fy, cx, cy = K
        cam = camera_for_images(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), records[0].depth, src)
    if distortion is not None:
        dist, dist_src = _distortion_option(distortion), "the distortion option"
    undistorter = None
    if dist is not None and not dist.is_zero:
        from iglnav_geo.geometry.camera import Undistorter

        undistorter = Undistorter(cam, dist, new_camera)
        meta["lens"] = {**undistorter.describe(), "source": dist_src}
        cam = undistorter.camera
    else:
        meta["lens"] = {"model": "pinhole (no lens distortion applied)", "source": dist_src}
    return Dataset(path, NAME, cam, records, depth_scale=DEPTH_SCALE, max_depth=max_depth, meta=meta,
                   undistorter=undistorter)


def open_image_pair(color, depth, camera: Optional[Camera] = None, depth_scale: float = DEPTH_SCALE,
                    T_world_cam: Optional[np.ndarray] = None, max_depth: Optional[float] = DEFAULT_MAX_DEPTH
                    ) -> Dataset:
    """One colour + depth image pair as a one-frame :class:`Dataset` (format ``pair``).

    Default ``depth_scale`` 5000 (TUM); the default camera is 525/525 centred at ((W-1)/2, (H-1)/2).
    """
    color, depth = Path(color), Path(depth)
    for f in (color, depth):
        if not f.is_file():
            raise DataError("image not found", str(f), "an existing image file")
    if camera is None:
        from iglnav_geo.data.images import image_size

        w, h = image_size(depth, "depth image")
        camera = Camera(w, h, 525.0, 525.0, (w - 1) / 2.0, (h - 1) / 2.0)
    rec = FrameRecord(color, depth, T_world_cam, 0.0, 0)
    return Dataset(depth.parent, "pair", camera, [rec], depth_scale=depth_scale, max_depth=max_depth,
                   meta={"world": "camera" if T_world_cam is None else "given"})


register(Reader(NAME, EXPECTS, detect, open, aliases=("tum-rgbd",)))

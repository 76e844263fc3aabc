"""7-Scenes / 3DMatch / SUN3D frame folders (format ``7scenes``; aliases ``3dmatch``, ``sun3d``).

Layout: ``frame-XXXXXX.color.{png,jpg}``, ``frame-XXXXXX.depth.png`` (uint16 millimetres, 65535 = invalid),
``frame-XXXXXX.pose.txt`` (4x4 camera-to-world, OpenCV camera axes), either in the folder itself or in its
``seq-NN/`` subfolders (concatenated in name order; they share the scene's world).
Intrinsics: ``camera-intrinsics.txt`` (3x3) in the folder or its parent; the original 7-Scenes has none, and then
fx = fy = 585, cx = 320, cy = 240 are used (``frame.meta["intrinsics"] == "default 7-Scenes"``).
World: when ``gravity-direction.txt`` (the gravity vector in the dataset world) is present the world is rotated so
that gravity is -z (``gravity_align=True``), otherwise the dataset's world is kept (``ds.meta["world"]``).
Timestamps: frame number / ``fps`` (30 Hz Kinect); successive ``seq-NN`` folders are offset to keep time increasing.
Frame ``index`` is the position in the whole dataset; the file number is ``frame.meta["frame_id"]`` (what
:meth:`Dataset.by_number` and ``--frames`` select by; absent numbers are gaps that ``iglnav info`` lists). A
frame whose colour image or pose file exists without its depth image is an error, never skipped.
Known: the raw 7-Scenes colour and depth are not registered: ``camera-intrinsics.txt`` (585) and the poses are
the DEPTH camera's; the colour camera has fx = fy = 525.5 and sits 2.4 cm to its +x, rotated 0.6 deg.

Options (all readers' commands pass them through ``open_dataset``):
  - ``registration``: "colour_to_depth" (default: colour sampled into the depth camera, colour-occluded depth
    dropped), "depth_to_colour" (depth splatted into the colour camera with a z-buffer; frames, camera and poses
    become the colour camera's) or "none" (the raw pixel-by-pixel pairing). See :mod:`iglnav_geo.data.calibration`.
    The default was chosen by measurement: depth edges lie 1.0 px (median) from colour edges on both shared
    segments with colour_to_depth, 1.0 / 1.4 px with depth_to_colour and 5.0 px with none; held-out colour PSNR of
    the default map (``iglnav bench map``; every 5th of frames 0..99, 6 views) 19.1 / 19.1 dB (0..299 / 300..499)
    with colour_to_depth, 18.9 / 19.0 with depth_to_colour, 15.2 / 16.3 with none. colour_to_depth also keeps the
    depth measurements unresampled (the poses and intrinsics stay the depth camera's).
  - ``calibration``: a colour-calibration JSON path; without it ``colour-calibration.json`` next to the data (the
    folder, its parent, a sibling ``*-pgt`` folder whose name starts the data folder's) is used, else the built-in
    7-Scenes values when the depth camera is 7-Scenes' (585, 320, 240, 640x480); otherwise no registration.
  - ``ground_truth``: "kinectfusion" (the ``.pose.txt`` files) or "sfm": the SfM pseudo ground truth
    (``sfm_file``, or ``sfm-*.txt`` found as the calibration is), aligned to the KinectFusion poses of the opened
    frames by one Umeyama similarity and converted to depth-camera poses (``ds.meta["ground_truth"]`` holds the
    alignment and its residual); ``sfm_frame_offset`` (default: inferred from a ``-FIRST-LAST`` folder name) maps
    renumbered frames onto the file's.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Optional

import numpy as np

from iglnav_geo.data.base import (DEFAULT_MAX_DEPTH, Dataset, FrameRecord, Reader, camera_for_images,
                                  first_existing, gravity_alignment, read_K_file, register)
from iglnav_geo.data.calibration import REGISTRATIONS, ColourCalibration
from iglnav_geo.data.frame import RGBDFrame
from iglnav_geo.data.poses import read_matrix_file
from iglnav_geo.errors import ConfigError, DataError, PoseError

NAME = "7scenes"
EXPECTS = "frame-XXXXXX.color.png|jpg + .depth.png (mm) [+ .pose.txt, camera-intrinsics.txt], or seq-NN/ folders"
DEFAULT_K = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])
_DEPTH_RE = re.compile(r"^frame-(\d+)\.depth\.png$")
_OTHER_RE = re.compile(r"^frame-(\d+)\.(?:color\.png|color\.jpg|pose\.txt)$")
DEFAULT_REGISTRATION = "colour_to_depth"
GROUND_TRUTHS = ("kinectfusion", "sfm")


class RegisteredDataset(Dataset):
    """A 7-Scenes-style dataset whose frames are registered on read (colour and depth in one camera)."""

    def __init__(self, *args, calibration: Optional[ColourCalibration] = None, registration: str = "none",
                 **kw):
        super().__init__(*args, **kw)
        self.calibration = calibration
        self.registration = registration

    def _view(self, records):
        return RegisteredDataset(self.path, self.format, self.camera, records, depth_scale=self.depth_scale,
                                 max_depth=self.max_depth, resize_color=self.resize_color, meta=self.meta,
                                 calibration=self.calibration, registration=self.registration)

    def load(self, rec: FrameRecord) -> RGBDFrame:
        from iglnav_geo.data.calibration import colour_to_depth, depth_to_colour
        from iglnav_geo.data.images import read_color, read_depth

        if self.registration == "none" or self.calibration is None:
            return super().load(rec)
        cal = self.calibration
        depth = read_depth(rec.depth, self.depth_scale, self.max_depth)
        rgb = read_color(rec.color)
        _check_image_size(depth, cal.depth_camera, rec.depth, "depth", cal.source)
        _check_image_size(rgb, cal.colour_camera, rec.color, "colour", cal.source)
        if self.registration == "colour_to_depth":
            rgb, depth, info = colour_to_depth(rgb, depth, cal)
        else:
            depth, info = depth_to_colour(depth, cal)
        meta = {"source": str(rec.color), "color_path": str(rec.color), "depth_path": str(rec.depth),
                "format": self.format, "registration": self.registration, **info,
                **self.meta.get("frame_meta", {}), **rec.meta}
        return RGBDFrame(rgb=rgb, depth=depth, camera=self.camera, T_world_cam=rec.T_world_cam,
                         timestamp=rec.timestamp, index=rec.index, meta=meta)

    def goal_image(self, i: int, name: Optional[str] = None, depth: bool = False):
        """Frame ``i``'s colour photo as a goal: ``(GoalImage, T_world_colour)`` (see :func:`goal_image`)."""
        return goal_image(self, i, name=name, depth=depth)

    def info(self) -> dict:
        d = super().info()
        d["registration"] = self.meta.get("registration")
        d["ground_truth"] = self.meta.get("ground_truth", {"source": "kinectfusion"}) if self.has_poses else None
        return d


def _check_image_size(img: np.ndarray, cam, path: Path, what: str, calibration: str = "") -> None:
    """A frame's image at another size than its camera: the error names the file and the size expected."""
    h, w = img.shape[:2]
    if (w, h) != (cam.width, cam.height):
        raise DataError(f"{what} image is {w}x{h} but the {what} camera is {cam.width}x{cam.height}", str(path),
                        f"every {what} image at {cam.width}x{cam.height}"
                        + (f" (the size in {calibration})" if calibration else ""))


def goal_image(ds: Dataset, i: int, name: Optional[str] = None, depth: bool = False):
    """The raw colour photo of frame ``i`` as a goal: ``(GoalImage(rgb, depth, colour camera), T_world_colour)``.

    The photo keeps its own camera (7-Scenes: fx = fy = 525.5) and its pose is the colour camera's,
    ``T_world_depth @ inv(T_colour_depth)``, in the dataset's world (the ground truth ``ds`` was opened with).
    ``depth=True`` adds the depth splatted into the colour camera (z-buffer), else ``depth`` is None. Without a
    calibration (a 3DMatch / SUN3D folder with none found or given) the photo keeps the dataset's camera and pose."""
    from iglnav_geo.data.calibration import depth_to_colour
    from iglnav_geo.data.images import read_color, read_depth
    from iglnav_geo.data.goal import GoalImage

    rec = ds.records[i] if i >= 0 else ds.records[len(ds) + i]
    cal = getattr(ds, "calibration", None)
    reg = getattr(ds, "registration", "none")
    T = rec.T_world_cam
    if cal is None:          # no calibration known (not 7-Scenes, none given): the photo is the dataset's frame
        f = ds.load(rec)     # (undistorted where the reader undistorts)
        return GoalImage(rgb=f.rgb, depth=f.depth if depth else None, camera=f.camera,
                         name=name or rec.color.name), T
    rgb = read_color(rec.color)
    _check_image_size(rgb, cal.colour_camera, rec.color, "colour", cal.source)
    if T is not None and reg != "depth_to_colour":      # the records hold depth-camera poses
        T = cal.colour_pose(T)
    d = None
    if depth:
        d = depth_to_colour(read_depth(rec.depth, ds.depth_scale, ds.max_depth), cal)[0]
    g = GoalImage(rgb=rgb, depth=d, camera=cal.colour_camera, hfov_hint=None,
                  name=name or f"{rec.meta.get('sequence', '')}/frame-{rec.meta.get('frame_id', rec.index):06d}")
    return g, T


def _frame_dirs(path: Path) -> list[Path]:
    if not path.is_dir():
        return []
    if any(_DEPTH_RE.match(p.name) for p in path.iterdir()):
        return [path]
    return [d for d in sorted(path.glob("seq*")) if d.is_dir() and any(_DEPTH_RE.match(p.name) for p in d.iterdir())]


def detect(path: Path) -> bool:
    return bool(_frame_dirs(path))


def open(path: Path, max_depth: Optional[float] = DEFAULT_MAX_DEPTH, gravity_align: bool = True,
         fps: float = 30.0, depth_scale: float = 1000.0, format_name: str = NAME,
         registration: Optional[str] = None, calibration=None, ground_truth: str = "kinectfusion",
         sfm_file=None, sfm_frame_offset: Optional[int] = None) -> Dataset:
    path = Path(path)
    if registration is not None and registration not in REGISTRATIONS:
        raise ConfigError(f"unknown registration '{registration}'", "registration", " | ".join(REGISTRATIONS))
    if ground_truth not in GROUND_TRUTHS:
        raise ConfigError(f"unknown ground truth '{ground_truth}'", "ground_truth", " | ".join(GROUND_TRUTHS))
    dirs = _frame_dirs(path)
    if not dirs:
        raise DataError("no frame-XXXXXX.depth.png files", str(path), EXPECTS)
    records: list[FrameRecord] = []
    t_offset = 0.0
    for d in dirs:
        frames = sorted((int(m.group(1)), p) for p in d.iterdir() if (m := _DEPTH_RE.match(p.name)))
        have = {num for num, _ in frames}
        for p in sorted(d.iterdir()):  # a colour image or pose without its depth image: never skipped silently
            m = _OTHER_RE.match(p.name)
            if m and int(m.group(1)) not in have:
                raise DataError("depth image not found", str(d / f"frame-{m.group(1)}.depth.png"),
                                f"a depth image for {p.name} (or remove the frame's other files)")
        t_last = t_offset
        for num, depth in frames:
            stem = depth.name[: -len(".depth.png")]
            color = first_existing(d / f"{stem}.color.png", d / f"{stem}.color.jpg")
            if color is None:
                raise DataError("colour image not found", f"{d / stem}.color.png (or .jpg)",
                                f"a colour image for {depth.name}")
            pose_file = d / f"{stem}.pose.txt"
            T = read_matrix_file(pose_file) if pose_file.is_file() else None
            t = t_offset + num / fps
            t_last = max(t_last, t)
            records.append(FrameRecord(color=color, depth=depth, T_world_cam=T, timestamp=t, index=len(records),
                                       meta={"frame_id": num, "sequence": d.name}))
        t_offset = t_last + 1.0
    n_pose = sum(r.T_world_cam is not None for r in records)
    if 0 < n_pose < len(records):
        missing = next(r for r in records if r.T_world_cam is None)
        raise PoseError("pose file not found", str(missing.depth.parent / (missing.depth.name[:-10] + ".pose.txt")),
                        "a .pose.txt for every frame (or for none)")

    meta: dict = {"world": "dataset (no gravity-direction.txt)"}
    k_file = first_existing(dirs[0] / "camera-intrinsics.txt", path / "camera-intrinsics.txt",
                            path.parent / "camera-intrinsics.txt")
    if k_file is not None:
        K = read_K_file(k_file)
        meta["intrinsics"] = str(k_file)
        where = str(k_file)
    else:
        K = DEFAULT_K
        meta["intrinsics"] = "default 7-Scenes"
        meta["frame_meta"] = {"intrinsics": "default 7-Scenes (fx=fy=585, cx=320, cy=240): no camera-intrinsics.txt"}
        where = "default 7-Scenes intrinsics"
    camera = camera_for_images(K, records[0].depth, where)
    cal, reg = _calibration(path, camera, registration, calibration, meta)
    if ground_truth == "sfm":
        records = _sfm_records(path, records, cal, sfm_file, sfm_frame_offset, meta)
    else:
        meta["ground_truth"] = {"source": "kinectfusion"}
    if reg == "depth_to_colour":
        camera = cal.colour_camera
        records = [FrameRecord(r.color, r.depth, None if r.T_world_cam is None else cal.colour_pose(r.T_world_cam),
                               r.timestamp, r.index, r.meta) for r in records]

    g_file = first_existing(dirs[0] / "gravity-direction.txt", path / "gravity-direction.txt",
                            path.parent / "gravity-direction.txt")
    if g_file is not None and gravity_align and n_pose:
        g = _read_gravity(g_file)
        A = gravity_alignment(g)
        records = [FrameRecord(r.color, r.depth, A @ r.T_world_cam, r.timestamp, r.index, r.meta) for r in records]
        meta["world"] = f"z-up: rotated so that the gravity of {g_file.name} is -z"
        meta["T_world_dataset"] = A.tolist()
    elif g_file is not None:
        meta["world"] = "dataset (gravity_align=False)"
    return RegisteredDataset(path, format_name, camera, records, depth_scale=depth_scale, max_depth=max_depth,
                             meta=meta, calibration=cal, registration=reg)


def _calibration(path: Path, depth_cam, registration: Optional[str], calibration, meta: dict):
    """The calibration in force and the registration model (recorded in ``meta["registration"]``)."""
    from iglnav_geo.data.calibration import find_calibration, load_calibration, sevenscenes_default

    if calibration is not None:
        cal = load_calibration(calibration)
    elif (found := find_calibration(path)) is not None:
        cal = load_calibration(found)
    else:
        cal = sevenscenes_default()
        same = (cal.depth_camera.width, cal.depth_camera.height, cal.depth_camera.fx, cal.depth_camera.fy,
                cal.depth_camera.cx, cal.depth_camera.cy) == (depth_cam.width, depth_cam.height, depth_cam.fx,
                                                             depth_cam.fy, depth_cam.cx, depth_cam.cy)
        if not same:
            cal = None
    if cal is not None:
        cal.check_size(depth_cam.width, depth_cam.height, str(path))
        dc = cal.depth_camera
        for k in ("fx", "fy", "cx", "cy"):
            if abs(getattr(dc, k) - getattr(depth_cam, k)) > 0.5:
                raise DataError(f"calibration key depth_camera.{k} is {getattr(dc, k):g} but the data's depth "
                                f"intrinsics have {getattr(depth_cam, k):g}", cal.source,
                                "the calibration of this dataset's depth camera")
    reg = registration or (DEFAULT_REGISTRATION if cal is not None else "none")
    if reg != "none" and cal is None:
        raise ConfigError(f"registration '{reg}' needs a colour calibration", str(path),
                          "a colour-calibration.json next to the data or --calibration FILE")
    meta["registration"] = {"model": reg, "calibration": None if cal is None else cal.to_dict()}
    if reg == "none":
        meta["registration"]["note"] = "colour paired with depth pixel by pixel at the depth camera's intrinsics"
    return cal, reg


def _sfm_records(path: Path, records: list, cal, sfm_file, frame_offset, meta: dict) -> list:
    from iglnav_geo.data.calibration import sevenscenes_default
    from iglnav_geo.data.pseudo_gt import find_sfm_file, infer_frame_offset, read_sfm_poses, sfm_depth_poses

    f = Path(sfm_file) if sfm_file is not None else find_sfm_file(path)
    if f is None:
        raise DataError("no SfM pseudo ground truth found", str(path),
                        "an sfm-*.txt next to the data (or a sibling *-pgt folder), or sfm_file")
    if not records or any(r.T_world_cam is None for r in records):
        raise PoseError("the SfM pseudo ground truth is aligned to the .pose.txt poses, which are missing",
                        str(path), "a .pose.txt for every frame")
    off = infer_frame_offset(path, len(records)) if frame_offset is None else int(frame_offset)
    sfm = read_sfm_poses(f)
    keys = [(r.meta.get("sequence"), int(r.meta["frame_id"])) for r in records]
    kf = np.stack([r.T_world_cam for r in records])
    T, report = sfm_depth_poses(sfm, keys, kf, cal or sevenscenes_default(), off, str(path))
    meta["ground_truth"] = {"source": "sfm", **report}
    return [FrameRecord(r.color, r.depth, T[j], r.timestamp, r.index, r.meta) for j, r in enumerate(records)]


def _read_gravity(path: Path) -> np.ndarray:
    try:
        g = np.array([float(x) for x in path.read_text().split()], dtype=np.float64)
    except ValueError:
        raise DataError("gravity direction holds a non-number", str(path), "3 numbers") from None
    if g.size != 3:
        raise DataError(f"gravity direction has {g.size} values", str(path), "3 numbers")
    if not np.all(np.isfinite(g)):
        raise DataError("gravity direction is not finite", str(path), "3 finite numbers")
    if np.linalg.norm(g) < 1e-9:
        raise DataError("gravity direction is all zero", str(path), "a non-zero vector (3 numbers)")
    return g


register(Reader(NAME, EXPECTS, detect, open, aliases=("3dmatch", "sun3d", "7-scenes")))


def reader_options(path, format: Optional[str] = None, registration: Optional[str] = None,
                   calibration: Optional[str] = None, ground_truth: Optional[str] = None) -> dict:
    """The ``open_dataset`` keyword arguments for the CLI's ``--registration``, ``--calibration`` and
    ``--ground-truth`` (only those given); a :class:`ConfigError` when they are given for a format without them."""
    from iglnav_geo.data.base import detect_format, get_reader

    opts = {k: v for k, v in (("registration", registration), ("calibration", calibration),
                              ("ground_truth", ground_truth)) if v is not None}
    if not opts:
        return opts
    fmt = format or detect_format(path)
    if fmt is not None and get_reader(fmt).name != NAME:
        opt = next(iter(opts))
        raise ConfigError(f"the reader option {opt} applies to 7-Scenes / 3DMatch / SUN3D folders, not '{fmt}'", opt,
                          "a 7scenes-format dataset")
    return opts

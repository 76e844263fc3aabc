"""Image-goal episodes: generation, and the episode file (Habitat ImageNav layout, gzip optional).

File layout (``.json`` or ``.json.gz``), positions in the project world (z-up, metres), quaternions TUM order
(qx, qy, qz, qw) like Habitat's ``[x, y, z, w]``::

    {"episodes": [{
        "episode_id": "0", "scene_id": "builtin:apartment-7",
        "start_position": [x, y, z], "start_rotation": [qx, qy, qz, qw],
        "goals": [{"position": [x, y, z], "rotation": [qx, qy, qz, qw]}],
        "info": {"geodesic_distance": m, "euclidean_distance": m, "difficulty": "easy", "path_type": "straight"},
        "geodesic_distance": m, "difficulty": "easy|medium|hard", "path_type": "straight|curved",
        "fov_split": "agent|narrow|wide",
        "goal_camera": {"hfov": deg, "width": px, "height": px, "fx", "fy", "cx", "cy",
                        "T_world_cam": 4x4, "height_above_floor": m, "pitch": deg},
        "shortest_paths": null, "start_room": null}],
     "iglnav": {"format": "iglnav-imagenav", "version": 1, "scene": SPEC, "up_axis": "z", "protocol": {...},
                "seed": S, "counts": {...}}}

``goals[0].position`` is the navigable point under the goal camera (where the agent must get to);
``goal_camera.T_world_cam`` is the camera-to-world pose of the goal photo (OpenCV axes), rendered at run time.

An episode may instead name an external goal photo (the deployment case: a real photo as the goal in a simulated
scan)::

    "goal_image": {"path": "goal.png",                      # PNG/JPEG, relative to the episode file's folder
                   "camera": {"width", "height", "fx", "fy", "cx", "cy"} | "cam.json" | null,
                   "hfov": deg,                             # only without "camera": intrinsics unknown, a hint
                   "depth": "goal_depth.png" | null,        # optional: 16-bit PNG (depth_scale) or float .npy (m)
                   "depth_scale": 1000.0}

Then the photo is read from the file, not rendered; ``goal_camera`` becomes optional and, when given, needs only
``T_world_cam`` (the photo's true pose, for the goal localization error; its intrinsics default to the photo's).
"""
from __future__ import annotations

import gzip
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from iglnav_geo.errors import ConfigError, DataError, EpisodeError, Hint, PoseError
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.sim.protocols import DIFFICULTY_BINS, Protocol, difficulty_of, path_type_of

FORMAT = "iglnav-imagenav"
VERSION = 1
MIN_GOAL_VALID_DEPTH = 0.7  # fraction of valid depth pixels a goal photo needs
MIN_GOAL_WALL_DISTANCE = 0.5  # metres: median depth of the photo's central third


@dataclass
class GoalCamera:
    camera: Camera
    T_world_cam: np.ndarray
    height_above_floor: float
    pitch: float  # radians

    def to_dict(self) -> dict:
        c = self.camera
        return {"hfov": math.degrees(c.hfov), "width": c.width, "height": c.height, "fx": c.fx, "fy": c.fy,
                "cx": c.cx, "cy": c.cy, "T_world_cam": np.asarray(self.T_world_cam).tolist(),
                "height_above_floor": self.height_above_floor, "pitch": math.degrees(self.pitch)}


@dataclass
class GoalImageRef:
    """An episode's external goal photo (``goal_image``): the file, its camera (or an HFOV hint), optional depth."""

    path: Path                         # resolved
    camera: Optional[Camera]           # None: intrinsics unknown (see hfov)
    hfov: Optional[float] = None       # radians, a hint when camera is None
    depth: Optional[Path] = None
    depth_scale: float = 1000.0
    raw: dict = field(default_factory=dict)  # as written in the file (paths as given)

    def to_dict(self) -> dict:
        return dict(self.raw)

    def load(self):
        """``(rgb uint8 (H, W, 3), depth metres float32 or None)``."""
        from iglnav_geo.data.images import read_color, read_depth

        rgb = read_color(self.path)
        depth = None
        if self.depth is not None:
            if self.depth.suffix == ".npy":
                depth = np.load(self.depth, allow_pickle=False).astype(np.float32)
                depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
            else:
                depth = read_depth(self.depth, self.depth_scale)
        return rgb, depth


@dataclass
class Episode:
    episode_id: str
    scene_id: str
    start_position: np.ndarray
    start_yaw: float
    goal_position: np.ndarray
    goal_yaw: float
    goal_camera: Optional[GoalCamera]  # None only with goal_image (no true pose known)
    geodesic_distance: float
    euclidean_distance: float
    difficulty: str
    path_type: str
    fov_split: str
    extra: dict = field(default_factory=dict)
    goal_image: Optional[GoalImageRef] = None

    def to_dict(self) -> dict:
        from iglnav_geo.sim.motion import quat_from_yaw

        info = {"geodesic_distance": self.geodesic_distance, "euclidean_distance": self.euclidean_distance,
                "difficulty": self.difficulty, "path_type": self.path_type}
        return {"episode_id": str(self.episode_id), "scene_id": self.scene_id,
                "start_position": [float(v) for v in self.start_position],
                "start_rotation": quat_from_yaw(self.start_yaw),
                "goals": [{"position": [float(v) for v in self.goal_position],
                           "rotation": quat_from_yaw(self.goal_yaw)}],
                "info": info, "geodesic_distance": self.geodesic_distance, "difficulty": self.difficulty,
                "path_type": self.path_type, "fov_split": self.fov_split,
                **({"goal_camera": self.goal_camera.to_dict()} if self.goal_camera is not None else {}),
                **({"goal_image": self.goal_image.to_dict()} if self.goal_image is not None else {}),
                "shortest_paths": None, "start_room": None, **self.extra}


@dataclass
class EpisodeSet:
    episodes: list
    meta: dict

    @property
    def protocol(self) -> Protocol:
        return Protocol.from_dict(self.meta["protocol"])

    def to_dict(self) -> dict:
        return {"episodes": [e.to_dict() for e in self.episodes], "iglnav": self.meta}


# ---------------------------------------------------------------------- file I/O
def save_episodes(path, episodes: EpisodeSet) -> None:
    """Write atomically; gzip when the name ends in ``.gz``."""
    from iglnav_geo.io_utils import atomic_path, json_default

    path = Path(path)
    data = json.dumps(episodes.to_dict(), default=json_default).encode()
    with atomic_path(path) as tmp:
        if path.suffix == ".gz":
            with gzip.open(tmp, "wb", compresslevel=6) as f:
                f.write(data)
        else:
            tmp.write_bytes(data)


def _fail(path, where: str, what: str, expected: str):
    raise EpisodeError(what, f"{path}: {where}", expected)


def _number(path, where, v, lo=-math.inf, hi=math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not (lo <= v <= hi):
        _fail(path, where, f"value is {v!r}", f"a finite number in [{lo:g}, {hi:g}]")
    return float(v)


def _vector(path, where, v, n: int) -> np.ndarray:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        _fail(path, where, f"value is {json.dumps(v)[:60]}", f"a list of {n} numbers")
    return np.array([_number(path, f"{where}[{i}]", x) for i, x in enumerate(v)])


def _float(path, where, v) -> float:
    """``float(v)`` (what the file's optional numbers have always accepted), the field named when it is none."""
    try:
        return float(v)
    except (TypeError, ValueError):
        _fail(path, where, f"value is {json.dumps(v)[:60]}", "a number")


def _get(path, d: dict, key: str, where: str):
    if not isinstance(d, dict) or key not in d:
        _fail(path, f"{where}.{key}" if where else key, "field is missing", f"field '{key}' (Habitat ImageNav layout)")
    return d[key]


def _pose(path, Tm, where: str) -> np.ndarray:
    from iglnav_geo.geometry.se3 import validate_pose

    try:
        return validate_pose(np.array(Tm, dtype=np.float64), where=f"{path}: {where}")
    except (ValueError, TypeError):
        _fail(path, where, "value is not a 4x4 matrix", "a 4x4 nested list")
    except PoseError as ex:
        raise EpisodeError(getattr(ex, "what", str(ex)), f"{path}: {where}",
                           getattr(ex, "expected", "a rigid 4x4 pose")) from None


def _image_size(path, g: GoalImageRef, where: str = "goal_image") -> tuple:
    from iglnav_geo.data.images import image_size

    try:
        return image_size(g.path, "goal image")
    except Exception as ex:  # unreadable or not an image: the key is named
        _fail(path, f"{where}.path", f"{g.path} cannot be read as an image ({getattr(ex, 'what', ex)})",
              "a PNG or JPEG photo")


def _goal_image_ref(path, g, where: str) -> GoalImageRef:
    """Validate an episode's ``goal_image`` (see the module docstring); paths resolve against the file's folder."""
    from iglnav_geo.errors import CameraError, DataError as _DataError

    if not isinstance(g, dict):
        _fail(path, where, "goal_image is not an object", '{"path": IMG, "camera": {...} | CAM.json | "hfov": deg}')
    unknown = sorted(set(g) - {"path", "camera", "hfov", "depth", "depth_scale"})
    if unknown:
        _fail(path, f"{where}.{unknown[0]}", "unknown key", "keys path, camera, hfov, depth, depth_scale")
    base = Path(path).resolve().parent

    def _file(key):
        v = g.get(key)
        if not isinstance(v, str) or not v:
            _fail(path, f"{where}.{key}", f"value is {v!r}", "a file path (relative to the episode file's folder)")
        p = Path(v) if Path(v).is_absolute() else base / v
        if not p.is_file():
            _fail(path, f"{where}.{key}", f"file {p} not found", "an existing file")
        return p

    img = _file("path")
    if "camera" in g and g["camera"] is not None and g.get("hfov") is not None:
        _fail(path, f"{where}.hfov", "both camera and hfov given", "at most one of them")
    cam, hfov = None, None
    try:
        if isinstance(g.get("camera"), dict):
            cam = Camera.from_dict(g["camera"], where=f"{path}: {where}.camera")
        elif isinstance(g.get("camera"), str):
            cam = Camera.from_json(_file("camera"))
        elif g.get("camera") is not None:
            _fail(path, f"{where}.camera", f"value is {json.dumps(g['camera'])[:60]}",
                  "an intrinsics object {width, height, fx, fy, cx, cy} or a camera JSON path")
    except (CameraError, _DataError) as ex:
        raise EpisodeError(ex.what, f"{path}: {where}.camera", ex.expected) from None
    if g.get("hfov") is not None:
        hfov = math.radians(_number(path, f"{where}.hfov", g["hfov"], 1.0, 179.0))
    if cam is None and hfov is None:
        _fail(path, f"{where}.camera", "neither camera nor hfov given",
              'the photo\'s intrinsics ("camera") or its horizontal field of view in degrees ("hfov")')
    depth = _file("depth") if g.get("depth") is not None else None
    scale = _number(path, f"{where}.depth_scale", g.get("depth_scale", 1000.0), 1e-6)
    ref = GoalImageRef(img, cam, hfov, depth, scale, raw=dict(g))
    w, h = _image_size(path, ref, where)
    if cam is not None and (cam.width, cam.height) != (w, h):
        _fail(path, f"{where}.camera", f"camera is {cam.width}x{cam.height} but the photo is {w}x{h}",
              "the photo's size")
    if depth is not None and depth.suffix != ".npy":
        from iglnav_geo.data.images import image_size

        if image_size(depth, "goal depth") != (w, h):
            _fail(path, f"{where}.depth", "depth image size differs from the photo's", "a depth image of the "
                  "photo's size")
    return ref


def load_episodes(path) -> EpisodeSet:
    """Read and validate an episode file; :class:`EpisodeError` names the offending field (``episodes[3].goals``)."""
    path = Path(path)
    eps, meta = _read_episode_document(path)
    out = [_parse_episode(path, e, f"episodes[{k}]") for k, e in enumerate(eps)]
    if "protocol" in meta:
        try:
            Protocol.from_dict(meta["protocol"])
        except (TypeError, ValueError, ConfigError) as ex:
            _fail(path, "iglnav.protocol", f"protocol is invalid ({ex})", "the protocol the generator wrote")
    return EpisodeSet(out, meta)


def _read_episode_document(path: Path) -> tuple[list, dict]:
    """The file's (gzip optional) JSON: its episode list (non-empty) and its ``iglnav`` metadata object."""
    if not path.is_file():
        raise DataError("episode file not found", str(path), "a .json or .json.gz episode file")
    try:
        raw = path.read_bytes()
        if raw[:2] == b"\x1f\x8b":
            raw = gzip.decompress(raw)
        doc = json.loads(raw.decode("utf-8"))
    except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise EpisodeError(f"episode file is not valid (gzipped) JSON ({e})", str(path),
                           "Habitat ImageNav JSON, gzip optional") from None
    if not isinstance(doc, dict):
        _fail(path, "top level", "file does not hold an object", '{"episodes": [...]}')
    eps = _get(path, doc, "episodes", "")
    if not isinstance(eps, list) or not eps:
        _fail(path, "episodes", "no episodes", "a non-empty list of episodes")
    meta = doc.get("iglnav", {})
    if not isinstance(meta, dict):
        _fail(path, "iglnav", "field is not an object", "the generator's metadata object")
    return eps, meta


def _parse_episode(path: Path, e, w: str) -> Episode:
    """One episode ``e`` (at ``w``, e.g. ``episodes[3]``), its fields checked in the file's order."""
    from iglnav_geo.sim.motion import yaw_from_quat

    if not isinstance(e, dict):
        _fail(path, w, "episode is not an object", "an object")
    eid = _get(path, e, "episode_id", w)
    scene_id = _get(path, e, "scene_id", w)
    if not isinstance(scene_id, str) or not scene_id:
        _fail(path, f"{w}.scene_id", f"value is {scene_id!r}", "a scene spec (mesh path or builtin:NAME-SEED)")
    sp, sq = _position_rotation(path, e, "start_position", "start_rotation", w)
    goals = _get(path, e, "goals", w)
    if not isinstance(goals, list) or not goals:
        _fail(path, f"{w}.goals", "no goals", "a list with one goal {position, rotation}")
    gp, gq = _position_rotation(path, goals[0], "position", "rotation", f"{w}.goals[0]")
    geo = _number(path, f"{w}.geodesic_distance", _get(path, e, "geodesic_distance", w), 0.0)
    diff = _get(path, e, "difficulty", w)
    if not isinstance(diff, str) or diff not in DIFFICULTY_BINS:
        _fail(path, f"{w}.difficulty", f"value is {diff!r}", f"one of {', '.join(DIFFICULTY_BINS)}")
    pt = _get(path, e, "path_type", w)
    if pt not in ("straight", "curved"):
        _fail(path, f"{w}.path_type", f"value is {pt!r}", "straight or curved")
    gimg = _goal_image_ref(path, e["goal_image"], f"{w}.goal_image") if e.get("goal_image") is not None else None
    info = e.get("info", {}) if isinstance(e.get("info", {}), dict) else {}
    eu = _float(path, f"{w}.info.euclidean_distance",
                info.get("euclidean_distance", np.linalg.norm(gp[:2] - sp[:2])))
    common = dict(episode_id=str(eid), scene_id=scene_id, start_position=sp, start_yaw=yaw_from_quat(sq),
                  goal_position=gp, goal_yaw=yaw_from_quat(gq), geodesic_distance=geo, euclidean_distance=eu,
                  difficulty=diff, path_type=pt, fov_split=str(e.get("fov_split", "agent")), goal_image=gimg)
    if gimg is not None and (e.get("goal_camera") is None or set(e["goal_camera"]) <= {"T_world_cam"}):
        return Episode(goal_camera=_photo_goal_camera(path, e.get("goal_camera"), gimg, gp, w), **common)
    return Episode(goal_camera=_rendered_goal_camera(path, _get(path, e, "goal_camera", w), gimg, gp,
                                                     f"{w}.goal_camera"), **common)


def _position_rotation(path: Path, d, pos_key: str, rot_key: str, w: str) -> tuple[np.ndarray, np.ndarray]:
    """A position (3 numbers) and a quaternion [x, y, z, w] of non-zero norm, at ``w.pos_key`` / ``w.rot_key``."""
    p = _vector(path, f"{w}.{pos_key}", _get(path, d, pos_key, w), 3)
    q = _vector(path, f"{w}.{rot_key}", _get(path, d, rot_key, w), 4)
    if np.linalg.norm(q) < 1e-6:
        _fail(path, f"{w}.{rot_key}", "quaternion has zero norm", "a unit quaternion [x, y, z, w]")
    return p, q


def _photo_goal_camera(path: Path, gc, gimg: GoalImageRef, gp: np.ndarray, w: str) -> Optional[GoalCamera]:
    """An external photo's goal camera: ``goal_camera``, when given, is its true pose only (intrinsics: the
    photo's); None without it."""
    if gc is None:
        return None
    T = _pose(path, gc.get("T_world_cam"), f"{w}.goal_camera.T_world_cam")
    cam = gimg.camera or Camera.from_hfov(*_image_size(path, gimg, f"{w}.goal_image"), gimg.hfov)
    return GoalCamera(cam, T, float(T[2, 3] - gp[2]), 0.0)


def _rendered_goal_camera(path: Path, gc, gimg: Optional[GoalImageRef], gp: np.ndarray, cw: str) -> GoalCamera:
    """The ``goal_camera`` object at ``cw``: intrinsics (fx, fy, cx, cy, else from hfov and size; an external
    photo's camera wins), pose, height above the floor and pitch."""
    hfov = _number(path, f"{cw}.hfov", _get(path, gc, "hfov", cw), 1.0, 179.0)
    width = _get(path, gc, "width", cw)
    height = _get(path, gc, "height", cw)
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            _fail(path, f"{cw}.{name}", f"value is {v!r}", "a positive integer (pixels)")
    if all(k in gc for k in ("fx", "fy", "cx", "cy")):
        cam = Camera.from_dict({k: gc[k] for k in ("width", "height", "fx", "fy", "cx", "cy")}, where=cw)
    else:
        cam = Camera.from_hfov(width, height, math.radians(hfov))
    T = _pose(path, _get(path, gc, "T_world_cam", cw), f"{cw}.T_world_cam")
    if gimg is not None and gimg.camera is not None:
        cam = gimg.camera
    height = _float(path, f"{cw}.height_above_floor", gc.get("height_above_floor", T[2, 3] - gp[2]))
    return GoalCamera(cam, T, height, math.radians(_float(path, f"{cw}.pitch", gc.get("pitch", 0.0))))


# ---------------------------------------------------------------------- generation
def goal_photo_ok(depth: np.ndarray) -> tuple[bool, str]:
    """Reject goal photos with too little valid depth or facing a wall closer than 0.5 m."""
    valid = depth > 0
    if valid.mean() < MIN_GOAL_VALID_DEPTH:
        return False, "valid_depth"
    h, w = depth.shape
    c = depth[h // 3: 2 * h // 3, w // 3: 2 * w // 3]
    cv = c[c > 0]
    if cv.size == 0 or float(np.median(cv)) < MIN_GOAL_WALL_DISTANCE:
        return False, "wall"
    return True, ""


def sample_goal_camera(rng: np.random.Generator, protocol: Protocol, goal_xy: np.ndarray, floor_z: float,
                       yaw: float) -> GoalCamera:
    from iglnav_geo.sim.motion import camera_pose

    if protocol.goal_camera == "freeview":
        agent_res = (protocol.agent_width, protocol.agent_height_px)
        choices = [r for r in protocol.goal_resolutions if tuple(r) != agent_res]
        w, h = choices[int(rng.integers(len(choices)))]
        hfov = math.radians(rng.uniform(*protocol.goal_hfov_range_deg))
        height = float(rng.uniform(*protocol.goal_height_range_m))
        pitch = math.radians(rng.uniform(*protocol.goal_pitch_range_deg))
        cam = Camera.from_hfov(int(w), int(h), hfov)
    else:
        cam = protocol.agent_camera()
        height = protocol.camera_height_m
        pitch = 0.0
    T = camera_pose(np.array([goal_xy[0], goal_xy[1], floor_z]), yaw, height, pitch)
    return GoalCamera(cam, T, height, pitch)


@dataclass
class _Sampling:
    """What every try of :func:`generate_episodes` samples in: the scene, its navigable grid (the largest
    component ``comp``, its mask, every cell's centre ``cell_xy``) and the rejection counts so far."""
    scene: object
    protocol: Protocol
    grid: object
    comp: int
    comp_mask: np.ndarray
    cell_xy: np.ndarray
    rejected: dict
    scene_id: str


def generate_episodes(scene, protocol: Protocol, n: int, seed: int, scene_id: Optional[str] = None,
                      max_goal_tries: int = 60, progress: Optional[Callable] = None) -> EpisodeSet:
    """``n`` episodes spread evenly over easy / medium / hard (a bin the scene cannot hold is reported in
    ``meta["counts"]``/``meta["shortfall"]`` rather than filled with other bins' episodes) and alternating straight /
    curved targets. Start and goal lie in the largest navigable component; deterministic in ``seed``."""
    from iglnav_geo.sim.navigable import build_navgrid

    if n <= 0:
        raise EpisodeError(f"asked for {n} episodes", "n", "a positive number", hint=Hint("n"))
    rng = np.random.default_rng(int(seed))
    grid = build_navgrid(scene, protocol.agent_radius_m, protocol.agent_height_m)
    comp = grid.largest_component()
    ny, nx = grid.shape
    jj, ii = np.meshgrid(np.arange(nx), np.arange(ny))
    cell_xy = np.stack([grid.origin[0] + jj * grid.cell, grid.origin[1] + ii * grid.cell], axis=-1)
    s = _Sampling(scene, protocol, grid, comp, grid.labels == comp, cell_xy,
                  {"valid_depth": 0, "wall": 0, "no_start_in_bin": 0}, scene_id or scene.name)
    bins = list(protocol.difficulty_bins.items())
    wanted = [bins[i % len(bins)][0] for i in range(n)]
    exhausted: set = set()
    episodes: list = []
    for k, diff in enumerate(wanted):
        if diff in exhausted:
            continue
        want_straight = (k // len(bins)) % 2 == 0
        for _ in range(max_goal_tries):
            ep = _try_episode(s, rng, protocol.difficulty_bins[diff], want_straight, str(len(episodes)))
            if ep is not None:
                episodes.append(ep)
                break
        else:
            exhausted.add(diff)
        if progress is not None:
            progress(1)
    if not episodes:
        raise EpisodeError("no episode could be generated", s.scene_id,
                           "a scene whose largest navigable area holds start-goal pairs 1.5-10 m apart")
    return EpisodeSet(episodes, _generation_meta(s, episodes, wanted, bins, seed, n))


def _try_episode(s: _Sampling, rng: np.random.Generator, bounds: tuple, want_straight: bool,
                 episode_id: str) -> Optional[Episode]:
    """One try: a goal (its photo must pass :func:`goal_photo_ok`), then a start at a geodesic distance within
    ``bounds`` (for a straight path, one whose geodesic is at most 1.15 x the straight line, where there is one);
    None, the reason counted in ``s.rejected``, when either fails."""
    from iglnav_geo.sim.motion import wrap_angle
    from iglnav_geo.sim.sensor import render_rgbd

    protocol, grid = s.protocol, s.grid
    lo, hi = bounds
    goal_xy = grid.sample_navigable(rng, s.comp)
    goal_yaw = float(rng.uniform(-math.pi, math.pi))
    gc = sample_goal_camera(rng, protocol, goal_xy, grid.floor_z, goal_yaw)
    _, depth = render_rgbd(s.scene, gc.camera.scaled(0.25) if gc.camera.width >= 160 else gc.camera,
                           gc.T_world_cam, protocol.max_depth_m)
    ok, why = goal_photo_ok(depth)
    if not ok:
        s.rejected[why] += 1
        return None
    field_ = grid.geodesic(goal_xy)
    D = field_.distance
    eu = np.linalg.norm(s.cell_xy - goal_xy, axis=-1)
    cand = s.comp_mask & np.isfinite(D) & (D >= lo + 0.05) & (D < hi - 0.05)
    if want_straight:
        c2 = cand & (D / np.maximum(eu, 1e-9) < 1.15)
        cand = c2 if c2.any() else cand
    idx = np.flatnonzero(cand)
    if len(idx) == 0:
        s.rejected["no_start_in_bin"] += 1
        return None
    i, j = np.unravel_index(idx[rng.integers(len(idx))], grid.shape)
    start_xy = s.cell_xy[i, j]
    if want_straight:
        start_yaw = wrap_angle(goal_yaw + math.radians(rng.uniform(-30.0, 30.0)))
    else:
        start_yaw = float(rng.uniform(-math.pi, math.pi))
    geo = float(field_.at(start_xy))
    euc = float(np.linalg.norm(start_xy - goal_xy))
    d_name = difficulty_of(geo, protocol.difficulty_bins)
    if d_name is None:
        return None
    return Episode(
        episode_id=episode_id, scene_id=s.scene_id,
        start_position=np.array([start_xy[0], start_xy[1], grid.floor_z]), start_yaw=start_yaw,
        goal_position=np.array([goal_xy[0], goal_xy[1], grid.floor_z]), goal_yaw=goal_yaw, goal_camera=gc,
        geodesic_distance=geo, euclidean_distance=euc, difficulty=d_name,
        path_type=path_type_of(geo, euc, wrap_angle(goal_yaw - start_yaw)), fov_split=protocol.fov_split)


def _generation_meta(s: _Sampling, episodes: list, wanted: list, bins: list, seed: int, n: int) -> dict:
    """The file's ``iglnav`` metadata: format, scene, protocol, seed, counts, shortfall, rejections, the grid."""
    counts = {d: sum(e.difficulty == d for e in episodes) for d, _ in bins}
    return {"format": FORMAT, "version": VERSION, "scene": s.scene_id,
            "up_axis": s.scene.meta.get("up_axis", "z"), "protocol": s.protocol.to_dict(), "seed": int(seed),
            "requested": int(n), "counts": counts,
            "path_types": {t: sum(e.path_type == t for e in episodes) for t in ("straight", "curved")},
            "shortfall": {d: wanted.count(d) - counts[d] for d, _ in bins if wanted.count(d) > counts[d]},
            "rejected": s.rejected, "navgrid": s.grid.to_dict()}

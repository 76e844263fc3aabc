"""Runner: evaluate goal localization (coarse, fine, full) on recorded data or simulator episodes.

Steps: open the data -> split frames into map frames and goal frames -> predict every map frame's Gaussians once
(:class:`MapBuilder`) -> for every goal: its own map, the map frames outside ``[goal - W, goal + W]`` merged in
frame order with ground-truth poses (with ``--goal-frames 5:300:20 --exclude-window 10`` the windows of all goals
together cover every frame, so one map without all of them would be empty) -> the goal photo
(:func:`goal_from_frame`, one small function so the goal source can be swapped) -> the stage -> errors against
the goal's true pose -> summary.

Stages are a registry: ``register_stage(name, fn)``; ``fn(ctx, goal, T_true, options) -> dict`` takes the
:class:`MapContext` (the built map: ``gmap``, ``embedding``, ``predictor``, ``gaussians()``, a per-run ``cache``
dict for objects a stage wants to keep between goals), the :class:`GoalImage`, its true ``T_world_cam`` (4x4, for
stages that need it only to report; a stage must not use it to localize) and the run's ``options`` dict. It
returns a dict holding ``"T_world_cam"`` (4x4, the stage's answer) and optionally ``"candidates"`` (a list of 4x4
poses, best first, for top-k recall), ``"status"`` and anything else JSON-able (kept in the per-goal row).
Stage ``coarse`` is :class:`iglnav_geo.localize.coarse.CoarseLocalizer`; ``fine`` and ``full`` live in
``iglnav_geo.pipelines.eval_fine``; :func:`register_builtin_stages` registers all three when this module loads.

Errors per goal: ``position_error_m`` (3-D distance of the camera centres) and ``direction_error_deg`` (angle
between the optical axes) of the top-1 answer; ``top5_position_error_m`` the smallest over the first 5 candidates.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Optional, Union

import numpy as np

from iglnav_geo.config import config_from_dict
from iglnav_geo.errors import ConfigError, DataError
from iglnav_geo.gaussians.types import Gaussians
from iglnav_geo.localize.types import GoalImage
from iglnav_geo.pipelines.localization_stages import coarse_stage

StageFn = Callable[["MapContext", GoalImage, np.ndarray, dict], dict]
STAGES: dict[str, StageFn] = {}
REPORTS: dict[str, Callable[[list], dict]] = {}   # stage -> rows -> the result's top-level entries (summary, ...)
SUMMARY_KEYS = ("goals", "recall_1m", "recall_1m_30deg", "top5_recall_1m", "median_position_error_m",
                "median_direction_error_deg", "seconds_per_goal")


def register_stage(name: str, fn: StageFn, report: Optional[Callable[[list], dict]] = None) -> None:
    """Add (or replace) a stage: ``fn(ctx, goal, T_true, options) -> {"T_world_cam": 4x4, ...}``; ``report(rows)``
    (optional) gives the result's top-level entries instead of ``{"summary": summarize(rows)}``."""
    STAGES[name] = fn
    if report is not None:
        REPORTS[name] = report


def report_rows(stage: str, rows: list) -> dict:
    fn = REPORTS.get(stage)
    return fn(rows) if fn is not None else {"summary": summarize(rows)}


def get_stage(name: str) -> StageFn:
    if name not in STAGES:
        raise ConfigError(f"unknown or unavailable stage '{name}'", "stage",
                          f"one of {', '.join(sorted(STAGES)) or 'coarse'}")
    return STAGES[name]


@dataclass
class EvalConfig:
    map_frames: str = "0:300:3"
    goal_frames: str = "5:300:20"
    exclude_window: int = 10
    stage: str = "coarse"
    goal_depth: bool = True          # False: goals without depth (frustum kernels)
    goal_intrinsics: bool = True     # False: goals without intrinsics (HFOV hypotheses)
    coarse: dict = field(default_factory=dict)       # CoarseConfig fields
    coarse_weights: Optional[str] = "default"        # f1/f2 heads: "default", None (untrained) or a path
    map: dict = field(default_factory=dict)          # GaussianMapConfig fields
    options: dict = field(default_factory=dict)      # free-form options handed to the stage
    explore_step_m: float = 1.0      # episodes: exploration sample spacing along the oracle path
    explore_yaws: int = 6            # episodes: look-around yaws at each sample
    torch_threads: int = 2
    map_cache: Optional[str] = None  # folder of per-goal embeddings (keyed by data, frames, map config) to reuse
    dataset: dict = field(default_factory=dict)      # open_dataset options (e.g. registration, ground_truth)
    goal_source: str = "frame"       # "frame": the reader's frame; "colour": the dataset's goal_image (its own
    #                                  colour camera and pose) where the reader has one; "freeview": a crop of
    #                                  that photo at another size with its own camera (freeview_goal)
    pictures_dir: Optional[str] = None  # per goal NAME.png: the goal photo beside the map's render at the pose
    #                                    found (fine / full, or any stage whose map is built); None: no pictures


class MapContext:
    """What a stage gets: the map built for this goal (``gmap``, its ``embedding``, the indices of the frames in
    it, the ``predictor`` that made it) and ``cache``, a dict shared by every goal of the run (for localizers a
    stage wants to keep). ``gmap`` may be given as a zero-argument callable: it is then built on first use (the
    coarse stage needs only the embedding, which ``--map-cache`` can hold)."""

    def __init__(self, gmap, embedding: dict, source: str, map_frames: list, cache: Optional[dict] = None,
                 predictor=None):
        self._gmap = gmap
        self.embedding = embedding
        self.source = source
        self.map_frames = map_frames
        self.cache = {} if cache is None else cache
        self._predictor = predictor
        self._gaussians = None

    @property
    def gmap(self):
        if callable(self._gmap) and not hasattr(self._gmap, "integrate"):
            self._gmap = self._gmap()
        return self._gmap

    @property
    def predictor(self):
        return self._predictor if self._predictor is not None else self.gmap.predictor

    def gaussians(self):
        """The map's live Gaussians (numpy :class:`~iglnav_geo.gaussians.types.Gaussians`), computed once."""
        if self._gaussians is None:
            self._gaussians = self.gmap.gaussians()
        return self._gaussians


def register_builtin_stages() -> None:
    """The stages that ship: ``coarse`` (:mod:`iglnav_geo.pipelines.localization_stages`), ``fine`` and ``full``
    (:mod:`iglnav_geo.pipelines.eval_fine`)."""
    from iglnav_geo.pipelines import eval_fine

    register_stage("coarse", coarse_stage)
    register_stage("fine", eval_fine.fine_stage, report=eval_fine.fine_report)
    register_stage("full", eval_fine.full_stage, report=eval_fine.fine_report)


register_builtin_stages()


# ------------------------------------------------------------------------------------------------ goals and maps
def goal_from_frame(frame, name: str, use_depth: bool = True, use_intrinsics: bool = True):
    """A recorded frame as a goal photo: ``(GoalImage, T_world_cam)``. Today the reader's frame (its colour with
    the frame's camera and pose); swap this function for a colour-camera goal source."""
    goal = GoalImage(rgb=frame.rgb, depth=frame.depth if use_depth else None,
                     camera=frame.camera if use_intrinsics else None, name=name)
    return goal, np.asarray(frame.T_world_cam, np.float64)


def freeview_goal(goal: GoalImage, rng: np.random.Generator, crop: tuple = (0.6, 0.7),
                  widths: tuple = (288, 400)) -> GoalImage:
    """A free-view goal from a photo with its camera: a crop of ``crop`` (fraction of width and height, drawn
    uniformly) at a random place, resized to a width drawn from ``widths`` (the crop's aspect kept), with the
    crop's own camera (the principal point moves with the crop); the depth is re-projected into the new camera
    (every valid pixel's 3-D point projected, the nearest kept per pixel). The pose is the photo's."""
    import cv2

    from iglnav_geo.geometry.camera import Camera

    cam = goal.camera
    if cam is None:
        raise ConfigError("a free-view goal needs the photo's camera", "goal_source", "a reader with intrinsics")
    f = float(rng.uniform(*crop))
    cw, ch = int(round(cam.width * f)), int(round(cam.height * f))
    x0, y0 = int(rng.integers(0, cam.width - cw + 1)), int(rng.integers(0, cam.height - ch + 1))
    W = int(rng.integers(widths[0], widths[1] + 1))
    H = int(round(W * ch / cw))
    sx, sy = W / cw, H / ch
    new = Camera(W, H, cam.fx * sx, cam.fy * sy, (cam.cx - x0 + 0.5) * sx - 0.5, (cam.cy - y0 + 0.5) * sy - 0.5)
    rgb = cv2.resize(np.ascontiguousarray(goal.rgb[y0:y0 + ch, x0:x0 + cw]), (W, H), interpolation=cv2.INTER_AREA)
    depth = None
    if goal.depth is not None:
        d = np.asarray(goal.depth, np.float32)
        v, u = np.nonzero(d > 0)
        z = d[v, u]
        x, y = (u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z
        pu = np.rint(new.fx * x / z + new.cx).astype(np.int64)
        pv = np.rint(new.fy * y / z + new.cy).astype(np.int64)
        ok = (pu >= 0) & (pu < W) & (pv >= 0) & (pv < H)
        flat = np.full(W * H, np.inf, np.float32)
        np.minimum.at(flat, pv[ok] * W + pu[ok], z[ok])
        flat[~np.isfinite(flat)] = 0.0
        depth = flat.reshape(H, W)
    return GoalImage(rgb=rgb, depth=depth, camera=new, name=goal.name)


def recorded_goal(ds, i: int, cfg: EvalConfig, seed: int = 0) -> tuple:
    """Goal ``i`` of a recording under ``cfg.goal_source``: ``(GoalImage, T_world_cam)``. ``frame``: the reader's
    frame; ``colour``: the dataset's colour photo (its own camera and pose) where the reader has one;
    ``freeview``: :func:`freeview_goal` of the colour photo (or of the frame), drawn from ``seed`` and the name."""
    name = f"frame-{i:06d}"
    if cfg.goal_source in ("colour", "freeview") and hasattr(ds, "goal_image"):
        goal, T = ds.goal_image(i, name=name, depth=cfg.goal_depth or cfg.goal_source == "freeview")
    else:
        goal, T = goal_from_frame(ds[i], name, True, True)
    if cfg.goal_source == "freeview":
        from iglnav_geo.pipelines.eval_fine import goal_rng

        goal = freeview_goal(goal, goal_rng(seed, name))
    if not cfg.goal_depth:
        goal.depth = None
    if not cfg.goal_intrinsics:
        goal.camera = None
    return goal, np.asarray(T, np.float64)


def split_frames(n: int, map_frames: str, goal_frames: str, exclude_window: int) -> tuple[list, dict]:
    """``(map frame indices, {goal index: the map frames of that goal's map})``: each goal gets the map frames
    outside ``[goal - W, goal + W]`` (so the goal itself is never in its map), inside ``range(n)``."""
    from iglnav_geo.data.selection import parse_slice

    if exclude_window < 0:
        raise ConfigError(f"exclude_window is {exclude_window}", "exclude_window", ">= 0 frames")
    goals = list(range(n))[parse_slice(goal_frames, "goal_frames")]
    if not goals:
        raise ConfigError(f"goal range '{goal_frames}' selects no frames of {n}", "goal_frames",
                          f"a range inside 0:{n}")
    maps = list(range(n))[parse_slice(map_frames, "map_frames")]
    per_goal = {g: [i for i in maps if abs(i - g) > exclude_window] for g in goals}
    empty = [g for g, m in per_goal.items() if not m]
    if not maps or empty:
        raise ConfigError(f"map range '{map_frames}' keeps no frame outside the exclude window of goal "
                          f"{empty[0] if empty else goals[0]}", "map_frames", "map frames away from the goals")
    return maps, per_goal


def _map_config(cfg: EvalConfig):
    from iglnav_geo.gaussians.embedding import PillarGridConfig
    from iglnav_geo.gaussians.map import GaussianMapConfig

    d = dict(cfg.map)
    emb = PillarGridConfig(**d.pop("embedding", {}))
    return GaussianMapConfig(**d, embedding=emb).validate()


def build_map(frames, cfg: EvalConfig, progress=None):
    from iglnav_geo.gaussians.map import GaussianMap

    gmap = GaussianMap(_map_config(cfg))
    it = frames if progress is None else progress(frames, total=len(frames), desc="mapping")
    for f in it:
        gmap.integrate(f)
    return gmap


class MapBuilder:
    """Maps of many frame subsets of one recording: every frame's Gaussians are predicted once, and a subset's
    map is made by merging the cached Gaussians in frame order, with :meth:`GaussianMap.integrate`'s pruning and
    budget schedule. The gravity alignment comes from the first frame of the recording's map range, so all maps
    share one grid frame."""

    def __init__(self, ds, indices: list, cfg: EvalConfig, progress=None):
        from iglnav_geo.gaussians.map import GaussianMap

        self.mcfg = _map_config(cfg)
        first = GaussianMap(self.mcfg)
        self.predictor = first.load_predictor()
        self.cache: dict = {}
        it = indices if progress is None else progress(indices, total=len(indices), desc="predicting")
        for k, i in enumerate(it):
            f = ds[i]
            if k == 0:
                first.integrate(f)
                self.T_align = first.T_align
                self.align_info = first.align_info
            self.cache[i] = Gaussians(**self.predictor.predict_frame(f.rgb, f.depth, f.camera.K, f.T_world_cam))

    def build(self, indices: list):
        from iglnav_geo.gaussians.map import GaussianMap

        gmap = GaussianMap(self.mcfg, T_align=self.T_align, predictor=self.predictor)
        gmap.align_info = dict(self.align_info)
        for i in indices:
            gmap.insert(self.cache[i])
            gmap.frames += 1
            if gmap.frames % gmap.config.prune_every == 0:
                gmap.prune()
            gmap.enforce_budget()
        return gmap


# ------------------------------------------------------------------------------------------------ errors
def pose_errors(T_est: Optional[np.ndarray], T_true: np.ndarray) -> tuple[float, float]:
    """(camera-centre distance m, optical-axis angle deg); (inf, 180) when there is no estimate."""
    if T_est is None:
        return math.inf, 180.0
    T_est = np.asarray(T_est, np.float64)
    dp = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    c = float(np.clip(T_est[:3, 2] @ T_true[:3, 2], -1.0, 1.0))
    return dp, math.degrees(math.acos(c))


def score_goal(out: dict, T_true: np.ndarray) -> dict:
    pe, de = pose_errors(out.get("T_world_cam"), T_true)
    cands = out.get("candidates") or ([out["T_world_cam"]] if out.get("T_world_cam") is not None else [])
    top5 = min([pose_errors(T, T_true)[0] for T in cands[:5]], default=math.inf)
    return {"position_error_m": pe, "direction_error_deg": de, "top5_position_error_m": top5}


def summarize(rows: list[dict]) -> dict:
    n = len(rows)
    if n == 0:
        return {k: (0 if k == "goals" else None) for k in SUMMARY_KEYS}
    pe = np.array([r["position_error_m"] for r in rows])
    de = np.array([r["direction_error_deg"] for r in rows])
    t5 = np.array([r["top5_position_error_m"] for r in rows])
    return {"goals": n, "recall_1m": float(np.mean(pe <= 1.0)),
            "recall_1m_30deg": float(np.mean((pe <= 1.0) & (de <= 30.0))),
            "top5_recall_1m": float(np.mean(t5 <= 1.0)), "median_position_error_m": float(np.median(pe)),
            "median_direction_error_deg": float(np.median(de)),
            "seconds_per_goal": float(np.mean([r["seconds"] for r in rows]))}


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def run_goals(goals: list, cfg: EvalConfig, progress=None) -> list[dict]:
    """``goals``: list of ``(ctx_or_callable, GoalImage, T_true, extra_row_dict)`` (a callable makes the goal's
    :class:`MapContext` when its turn comes). Returns per-goal rows."""
    stage = get_stage(cfg.stage)
    options = {"coarse": dict(cfg.coarse), "coarse_weights": cfg.coarse_weights, **cfg.options}
    rows = []
    it = goals if progress is None else progress(goals, total=len(goals), desc=f"goals ({cfg.stage})")
    for ctx, goal, T_true, extra in it:
        if callable(ctx):
            ctx = ctx()
        t0 = time.perf_counter()
        out = stage(ctx, goal, T_true, options)
        sec = time.perf_counter() - t0
        row = {"name": goal.name, **extra, **score_goal(out, T_true), "seconds": sec,
               "T_true": T_true.tolist()}
        row.update({k: _jsonable(v) for k, v in out.items() if k != "candidates"})
        row["candidates"] = [np.asarray(T).tolist() for T in (out.get("candidates") or [])[:5]]
        if cfg.pictures_dir:
            from iglnav_geo.pipelines.plots import label_goal_picture

            row["picture"] = goal_picture(ctx, goal, out.get("T_world_cam"), Path(cfg.pictures_dir))
            label_goal_picture(row["picture"], row)  # which half is which, the status, the error
        rows.append(row)
    return rows


def goal_picture(ctx: MapContext, goal: GoalImage, T_est, folder: Path, max_width: int = 480) -> Optional[str]:
    """``folder/NAME.png``: the goal photo beside the map's colour render at ``T_est`` with the goal's camera
    (grey where the map has nothing, or a note when no pose was found). Returns its absolute path, None without
    camera."""
    import cv2

    from iglnav_geo.pipelines.plots import write_png

    if goal.camera is None:
        return None
    cam = goal.camera
    s = min(1.0, max_width / cam.width)
    small = cam.scaled(s) if hasattr(cam, "scaled") and s < 1.0 else cam
    photo = cv2.resize(goal.rgb, (small.width, small.height), interpolation=cv2.INTER_AREA)
    if T_est is None:
        render = np.full_like(photo, 200)
        cv2.putText(render, "not localized", (10, small.height // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (80, 0, 0), 2)
    else:
        from iglnav_geo.render.rasterize import rasterize

        rgb, _, alpha, _ = rasterize(ctx.gaussians(), small, np.asarray(T_est, np.float64))
        rgb, alpha = np.asarray(rgb), np.asarray(alpha)[..., None]
        render = np.clip(255 * (rgb + (1 - alpha) * 0.5), 0, 255).astype(np.uint8)
    folder.mkdir(parents=True, exist_ok=True)
    gap = np.full((small.height, 6, 3), 255, np.uint8)
    path = folder / f"{goal.name}.png"
    write_png(path, np.ascontiguousarray(np.concatenate([photo, gap, render], 1)[..., ::-1]))
    return str(path.resolve())  # absolute: R.json is read from anywhere (the notebook also tries R.json's folder)


# ------------------------------------------------------------------------------------------------ runners
def _setup(cfg: EvalConfig) -> None:
    if cfg.torch_threads:
        import torch

        torch.set_num_threads(cfg.torch_threads)
    get_stage(cfg.stage)  # fail early on an unknown stage
    from iglnav_geo.localize.coarse import CoarseConfig

    config_from_dict(CoarseConfig, cfg.coarse, "coarse options").validate()


def map_cache_key(data: Union[str, Path], frames: list, map_config: dict, dataset_options: dict) -> str:
    """File name of one cached map embedding: a hash of the data's path, the map frames, the map config and the
    reader options (registration, calibration, ground truth, ...), so a map built under other reader options
    (another registration or calibration, other poses) is never reused."""
    import hashlib
    import json

    blob = json.dumps([str(Path(data).resolve()), [int(i) for i in frames], map_config,
                       {str(k): dataset_options[k] for k in sorted(dataset_options or {})}], sort_keys=True,
                      default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:20] + ".npz"


def run_recorded(data: Union[str, Path], cfg: EvalConfig, progress=None) -> dict:
    """Goals are frames of the recording that are not in the map."""
    from iglnav_geo.data import open_dataset

    _setup(cfg)
    ds = open_dataset(data, **cfg.dataset)
    if not ds.has_poses:
        raise DataError("the dataset has no poses", str(data), "recorded data with ground-truth poses")
    map_idx, per_goal = split_frames(len(ds), cfg.map_frames, cfg.goal_frames, cfg.exclude_window)
    poses_all = np.asarray(ds.poses(), np.float64)
    mcfg = _map_config(cfg)
    state: dict = {}
    map_stats: list = []
    shared: dict = {}

    def builder() -> MapBuilder:
        if "builder" not in state:
            t0 = time.perf_counter()
            state["builder"] = MapBuilder(ds, map_idx, cfg, progress)
            state["predict_seconds"] = time.perf_counter() - t0
        return state["builder"]

    def predictor():
        if "predictor" not in state:
            from iglnav_geo.gaussians.map import GaussianMap

            state["predictor"] = builder().predictor if "builder" in state else GaussianMap(mcfg).load_predictor()
        return state["predictor"]

    def build(idx: list):
        t = time.perf_counter()
        gmap = builder().build(idx)
        map_stats.append({"frames": len(idx), "gaussians": len(gmap), "seconds": time.perf_counter() - t})
        return gmap

    def context(idx: list):
        def make():
            key = None
            if cfg.map_cache:
                key = Path(cfg.map_cache) / map_cache_key(data, idx, mcfg.to_dict(), cfg.dataset)
                if key.is_file():
                    from iglnav_geo.gaussians.embedding import load_embedding

                    return MapContext(lambda: build(idx), load_embedding(key), str(data), idx, shared, predictor())
            gmap = build(idx)
            emb = gmap.embedding()
            if key is not None:
                key.parent.mkdir(parents=True, exist_ok=True)
                gmap.grid.save(key)
            return MapContext(gmap, emb, str(data), idx, shared, gmap.predictor)
        return make

    goals = []
    for i, idx in per_goal.items():
        goal, T = recorded_goal(ds, i, cfg, int(cfg.options.get("seed") or 0))
        near = np.linalg.norm(poses_all[idx, :3, 3] - T[:3, 3], axis=1).min() if len(idx) else math.nan
        goals.append((context(idx), goal, T, {"frame": i, "map_frames": len(idx), "nearest_map_frame_m": float(near),
                                              "hfov_deg": math.degrees(goal.camera.hfov) if goal.camera else None}))
    rows = run_goals(goals, cfg, progress)
    b = state.get("builder")
    return {**report_rows(cfg.stage, rows), "goals": rows,
            "map": {"frames": len(map_idx), "per_goal": "map frames outside each goal's exclude window",
                    "predict_seconds": state.get("predict_seconds"), "maps_built": len(map_stats),
                    "build_seconds_median": float(np.median([m["seconds"] for m in map_stats])) if map_stats
                    else None, "gaussians_median": float(np.median([m["gaussians"] for m in map_stats]))
                    if map_stats else None, "alignment": b.align_info if b is not None else "from --map-cache"},
            "config": {"data": str(data), **asdict(cfg)}}


def explore_frames(sim, episodes, step_m: float, yaws: int):
    """The map's input for simulator episodes: along each episode's oracle (geodesic) path from start to goal,
    every ``step_m`` metres, a look-around of ``yaws`` agent-camera views."""
    frames = []
    for ep in episodes:
        field_ = sim.grid.geodesic(ep.goal_position[:2])
        path = field_.grid_path(ep.start_position[:2])
        if len(path) == 0:
            continue
        seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
        marks = np.arange(0.0, seg[-1] + 1e-9, step_m)
        pts = path[np.searchsorted(seg, marks).clip(0, len(path) - 1)]
        for p in pts:
            for k in range(yaws):
                pos = np.array([p[0], p[1], sim.grid.floor_z])
                from iglnav_geo.sim.motion import camera_pose

                T = camera_pose(pos, 2 * math.pi * k / yaws, sim.protocol.camera_height_m)
                frames.append(sim.sensor.frame(T, index=len(frames), timestamp=float(len(frames))))
    return frames


def mapped_fraction(embedding: dict, goal: GoalImage, T_true: np.ndarray, step: int = 8) -> float:
    """Fraction of the goal's valid depth pixels whose 3-D point falls in an occupied embedding voxel (or a
    neighbour): how much of the view the map has seen."""
    if goal.depth is None or goal.camera is None:
        return float("nan")
    d = np.asarray(goal.depth)[::step, ::step]
    v, u = np.mgrid[0:goal.depth.shape[0]:step, 0:goal.depth.shape[1]:step]
    ok = d > 0
    if not ok.any():
        return 0.0
    c = goal.camera
    P = np.stack([(u[ok] - c.cx) / c.fx * d[ok], (v[ok] - c.cy) / c.fy * d[ok], d[ok]], 1)
    Pw = P @ T_true[:3, :3].T + T_true[:3, 3]
    T = np.asarray(embedding["T_align"])
    Pa = Pw @ T[:3, :3].T + T[:3, 3]
    s = np.array([embedding["cell_size"], embedding["cell_size"], embedding["z_bin"]])
    idx = np.floor((Pa - embedding["origin"]) / s).astype(int)
    occ = np.asarray(embedding["counts"]) > 0
    from scipy.ndimage import binary_dilation

    occ = binary_dilation(occ, iterations=1)
    inside = np.all((idx >= 0) & (idx < occ.shape), 1)
    hit = np.zeros(len(idx), bool)
    hit[inside] = occ[tuple(idx[inside].T)]
    return float(hit.mean())


def run_episodes(episodes_file: Union[str, Path], cfg: EvalConfig, progress=None) -> dict:
    """Goals are the episodes' goal photos (their own camera), the map an exploration of each scene (the oracle
    path of every episode in it plus look-arounds, see :func:`explore_frames`). Summary over all goals and over
    goals whose view is at least half mapped (``summary_half_mapped``)."""
    from iglnav_geo.sim.episodes import load_episodes
    from iglnav_geo.sim.motion import Simulator
    from iglnav_geo.sim.scenes import load_scene
    from iglnav_geo.sim.sensor import render_rgbd

    _setup(cfg)
    es = load_episodes(episodes_file)
    protocol = es.protocol
    by_scene: dict = {}
    for ep in es.episodes:
        by_scene.setdefault(ep.scene_id, []).append(ep)
    rows, maps, shared = [], {}, {}
    for scene_id, eps in by_scene.items():
        scene = load_scene(scene_id)
        sim = Simulator(scene, protocol)
        t0 = time.perf_counter()
        frames = explore_frames(sim, eps, cfg.explore_step_m, cfg.explore_yaws)
        gmap = build_map(frames, cfg, progress)
        ctx = MapContext(gmap, gmap.embedding(), scene_id, list(range(len(frames))), shared, gmap.predictor)
        maps[scene_id] = {"frames": len(frames), "gaussians": len(gmap), "seconds": time.perf_counter() - t0,
                          "exploration": f"oracle path start->goal, every {cfg.explore_step_m} m, "
                                         f"{cfg.explore_yaws} look-around yaws"}
        goals = []
        for ep in eps:
            gc = ep.goal_camera
            rgb, depth = render_rgbd(scene, gc.camera, gc.T_world_cam, protocol.max_depth_m)
            full = GoalImage(rgb, depth, gc.camera, name=f"episode-{ep.episode_id}")
            frac = mapped_fraction(ctx.embedding, full, np.asarray(gc.T_world_cam))
            goal = GoalImage(rgb, depth if cfg.goal_depth else None, gc.camera if cfg.goal_intrinsics else None,
                             name=full.name)
            # the fine stage's --init stopper walks the agent along this episode's oracle path
            shared.setdefault("episodes", {})[full.name] = {"sim": sim, "episode": ep}
            goals.append((ctx, goal, np.asarray(gc.T_world_cam, np.float64),
                          {"episode_id": ep.episode_id, "scene_id": scene_id, "fov_split": ep.fov_split,
                           "hfov_deg": math.degrees(gc.camera.hfov), "mapped_fraction": frac}))
        rows += run_goals(goals, cfg, progress)
    half = [r for r in rows if r["mapped_fraction"] >= 0.5]
    rep = report_rows(cfg.stage, rows)
    return {**rep, "summary_half_mapped": report_rows(cfg.stage, half)["summary"], "goals": rows, "maps": maps,
            "config": {"episodes": str(episodes_file), **asdict(cfg)}}

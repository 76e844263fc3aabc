"""The jobs behind ``iglnav eval-localization``, ``iglnav localize-coarse`` and ``iglnav localize``: command-line
options -> the config each runs (an :class:`~iglnav_geo.pipelines.eval_localization.EvalConfig`, a coarse config, a
LocalizeConfig), every check before any work, the run, and the files written.

    >>> cfg = eval_config(options, given={"stage"})      # options: the command's parameters by name
    >>> res = run_eval("../shared/data/7scenes-redkitchen", None, "r.json", cfg)   # writes r.json, r.cdf.png
    >>> job = LocalizeJob("m", ("goal.jpg", None, "cam.json", None), None, "pose.json", 3)
    >>> res = job.run(localize_config({"matcher": "orb", "polish": False}, 3, None, None, set()))
"""
from __future__ import annotations

import copy
from typing import Callable, Optional

from iglnav_geo.errors import ConfigError


def parse_pitch_band(text: str) -> tuple:
    try:
        lo, hi = (float(v) for v in text.split(":"))
    except ValueError:
        raise ConfigError(f"pitch band '{text}'", "--pitch-band", "LO:HI in degrees, e.g. -40:40") from None
    if not lo <= hi:
        raise ConfigError(f"pitch band '{text}' is empty", "--pitch-band", "LO <= HI")
    return (lo, hi)


def coarse_options(level: int, pitch_band: str, voxel: float, kernel_size: int, variant: str) -> dict:
    from iglnav_geo.localize.coarse import CoarseConfig, search_directions

    d = {"level": level, "pitch_band_deg": parse_pitch_band(pitch_band), "voxel": voxel, "kernel_size": kernel_size,
         "variant": variant}
    CoarseConfig(**d).validate()
    search_directions(level, d["pitch_band_deg"])  # an empty band fails here, before any work
    return d


# command-line option -> (EvalConfig field, key inside that field's dict or None): what a --config file's value
# gives way to when the option is given
EVAL_FIELDS = {"map_frames": ("map_frames", None), "goal_frames": ("goal_frames", None),
                "exclude_window": ("exclude_window", None), "stage": ("stage", None),
                "no_goal_depth": ("goal_depth", None), "no_goal_intrinsics": ("goal_intrinsics", None),
                "level": ("coarse", "level"), "pitch_band": ("coarse", "pitch_band_deg"), "voxel": ("coarse", "voxel"),
                "kernel_size": ("coarse", "kernel_size"), "variant": ("coarse", "variant"),
                "weights": ("coarse_weights", None), "threads": ("torch_threads", None),
                "map_cache": ("map_cache", None), "init": ("options", "init"), "seed": ("options", "seed"),
                "matcher": ("options", "fine"), "map_voxel": ("map", "voxel_size"), "map_stride": ("map", "stride"),
                "goal_source": ("goal_source", None), "registration": ("dataset", "registration"),
                "calibration": ("dataset", "calibration"), "ground_truth": ("dataset", "ground_truth")}


def merge_eval_config(given: set, file_cfg, cli_cfg):
    """The --config file's EvalConfig with every option in ``given`` (given on the command line) taken from
    ``cli_cfg``."""
    out = copy.deepcopy(file_cfg)
    for option, (name, key) in EVAL_FIELDS.items():
        if option not in given:
            continue
        value = getattr(cli_cfg, name)
        if key is None:
            setattr(out, name, value)
        elif key in value:
            getattr(out, name)[key] = value[key]
    if out.stage in ("fine", "full"):  # the fine stage's map defaults, unless the file or the options set them
        out.map.setdefault("voxel_size", 0.01)
        out.map.setdefault("stride", 2)
        out.options.setdefault("init", cli_cfg.options.get("init"))
    out.pictures_dir = cli_cfg.pictures_dir
    return out


def weights_option(text: str) -> Optional[str]:
    return None if text.lower() in ("none", "untrained") else text


def eval_config(o: dict, given: set, file_cfg=None):
    """``iglnav eval-localization``'s options ``o`` (by parameter name) -> the EvalConfig it runs; ``given``: the
    options set on the command line (they win over ``file_cfg``, the --config file's). Every check before any
    work."""
    from iglnav_geo.pipelines.eval_localization import EvalConfig, get_stage

    stage, init, seed, matcher = o["stage"], o["init"], o["seed"], o["matcher"]
    map_voxel, map_stride, out = o["map_voxel"], o["map_stride"], o["out"]
    if file_cfg is not None:
        stage = stage if "stage" in given else file_cfg.stage
        fo = file_cfg.options
        init = init if "init" in given else fo.get("init", init)
        seed = seed if "seed" in given else fo.get("seed", seed)
        matcher = matcher if "matcher" in given else (fo.get("fine") or {}).get("matcher", matcher)
    if (o["data"] is None) == (o["episodes"] is None):
        raise ConfigError("give either DATA or --episodes", "command line", "exactly one goal source")
    if not out.endswith(".json"):
        raise ConfigError(f"output '{out}'", "--out", "a .json file name")
    get_stage(stage)
    fine = stage in ("fine", "full")
    options: dict = {}
    map_opts: dict = {}
    if fine:
        from iglnav_geo.localize.fine import FineConfig
        from iglnav_geo.pipelines.eval_fine import parse_init

        if stage == "fine":
            init = init or "perturb:0.5m,20deg"
        parse_init(init)
        options = {"init": init, "seed": seed, "fine": {"matcher": matcher}}
        FineConfig(matcher=matcher).validate()
        map_voxel = 0.01 if map_voxel is None else map_voxel
        map_stride = 2 if map_stride is None else map_stride
    elif init is not None:
        raise ConfigError("--init applies to the fine stage", "--init", "--stage fine (or leave --init out)")
    if map_voxel is not None:
        map_opts["voxel_size"] = map_voxel
    if map_stride is not None:
        map_opts["stride"] = map_stride
    if o["goal_source"] not in ("frame", "colour", "freeview"):
        raise ConfigError(f"goal source '{o['goal_source']}'", "--goal-source", "frame, colour or freeview")
    cfg = EvalConfig(map_frames=o["map_frames"], goal_frames=o["goal_frames"], exclude_window=o["exclude_window"],
                     stage=stage, goal_depth=not o["no_goal_depth"], goal_intrinsics=not o["no_goal_intrinsics"],
                     coarse=coarse_options(o["level"], o["pitch_band"], o["voxel"], o["kernel_size"], o["variant"]),
                     coarse_weights=weights_option(o["weights"]), torch_threads=o["threads"],
                     map_cache=o["map_cache"], options=options, map=map_opts, goal_source=o["goal_source"],
                     pictures_dir=out[:-len(".json")] + ".goals" if fine else None)
    if not o["episodes"]:
        from iglnav_geo.data.sevenscenes import reader_options

        cfg.dataset = reader_options(o["data"], None, o["registration"], o["calibration"], o["ground_truth"])
    if file_cfg is not None:
        cfg = merge_eval_config(given, file_cfg, cfg)
    return cfg


def run_eval(data: Optional[str], episodes: Optional[str], out: str, cfg, progress: Optional[Callable] = None):
    """Run the evaluation; write OUT (R.json), R.cdf.png and, for fine / full, R.goals/. Returns R.json's object."""
    from iglnav_geo.io_utils import atomic_write_json
    from iglnav_geo.pipelines.eval_localization import run_episodes, run_recorded
    from iglnav_geo.pipelines.plots import localization_plots

    from pathlib import Path

    res = run_episodes(episodes, cfg, progress) if episodes else run_recorded(data, cfg, progress)
    Path(out).parent.mkdir(parents=True, exist_ok=True)   # a new --out folder (checked before the work)
    cdf = localization_plots(res, out[:-len(".json")] + ".cdf.png")
    res["files"] = {"cdf": str(cdf) if cdf else None, "pictures": cfg.pictures_dir}
    atomic_write_json(out, res)
    return res


def coarse_job(map_dir: str, goal_inputs: tuple, opts: dict, weights: str, out: str) -> tuple:
    """``iglnav localize-coarse``: the coarse search of one goal photo (``goal_inputs`` as :func:`read_goal` takes
    them) in a saved map; writes OUT (candidates, BEV score map, config). Returns (OUT's object, the result)."""
    import json
    from pathlib import Path

    from iglnav_geo.errors import DataError
    from iglnav_geo.gaussians.embedding import load_embedding
    from iglnav_geo.io_utils import atomic_write_json
    from iglnav_geo.localize.coarse import CoarseConfig, CoarseLocalizer

    mdir = Path(map_dir)
    if not (mdir / "embedding.npz").is_file():
        raise DataError("map folder has no embedding.npz", str(mdir), "a folder written by iglnav map")
    emb = load_embedding(mdir / "embedding.npz")
    goal = read_goal(*goal_inputs)  # the same checks as `iglnav localize`
    pred_weights = None
    cfg_file = mdir / "config.json"
    if cfg_file.is_file():
        pred_weights = json.loads(cfg_file.read_text()).get("map", {}).get("weights")
    loc = CoarseLocalizer(CoarseConfig(**opts, predictor_weights=pred_weights), weights=weights_option(weights))
    from iglnav_geo.gaussians.ply import load_ply

    res = loc.search(emb, goal, gaussians=lambda: load_ply(mdir / "map.ply"))   # read only for a goal without depth
    result = {"candidates": [c.to_dict() for c in res.candidates], "bev_score": res.bev_score.tolist(),
              "bev_origin": res.bev_origin.tolist(), "cell_size": res.cell_size, "seconds": res.seconds,
              "info": res.info, "config": loc.config.to_dict()}
    atomic_write_json(out, result)
    return result, res


def read_goal(goal_rgb: str, goal_depth: Optional[str], goal_camera: Optional[str], goal_hfov: Optional[float]):
    """The CLI's goal inputs -> :class:`GoalImage` (every check before any work: bad input is one error)."""
    import math
    from pathlib import Path

    import numpy as np

    from iglnav_geo.data.images import read_color, read_depth
    from iglnav_geo.errors import CameraError, ConfigError, DataError
    from iglnav_geo.geometry.camera import Undistorter, read_camera
    from iglnav_geo.localize.types import GoalImage

    if goal_camera is not None and goal_hfov is not None:
        raise ConfigError("both --goal-camera and --goal-hfov given", "command line", "at most one of them")
    if goal_hfov is not None and not 0.0 < goal_hfov < 180.0:
        raise ConfigError(f"goal hfov {goal_hfov}", "--goal-hfov", "degrees in (0, 180)")
    rgb = read_color(goal_rgb)
    h, w = rgb.shape[:2]
    depth = None
    if goal_depth is not None:
        if goal_depth.endswith(".npy"):
            try:
                depth = np.load(goal_depth, allow_pickle=False)
            except (ValueError, OSError) as e:
                raise DataError(f"depth file cannot be read ({e})", goal_depth, "a float32 .npy in metres") from None
            if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
                raise DataError(f"depth array has shape {depth.shape} and dtype {depth.dtype}", goal_depth,
                                "a 2-D float .npy in metres")
            depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
        else:
            depth = read_depth(goal_depth, 1000.0)
        if depth.shape != (h, w):
            raise DataError(f"goal depth is {depth.shape[1]}x{depth.shape[0]} but the photo is {w}x{h}", goal_depth,
                            "a depth image of the photo's size")
        if not (depth > 0).any():
            raise DataError("goal depth has no valid pixel", goal_depth, "depth in millimetres, 0 = invalid")
    cam = None
    if goal_camera is not None:
        cam, dist = read_camera(goal_camera)
        if (cam.width, cam.height) != (w, h):
            raise CameraError(f"camera is {cam.width}x{cam.height} but the photo is {w}x{h}", goal_camera,
                              "the photo's size")
        if dist is not None and not dist.is_zero:  # undistorted once here: the stages after see a pinhole camera
            und = Undistorter(cam, dist)
            rgb, cam = und.rgb(rgb), und.camera
            depth = None if depth is None else und.depth(depth)
    return GoalImage(rgb, depth, cam, None if goal_hfov is None else math.radians(goal_hfov), Path(goal_rgb).name)


class LocalizeJob:
    """``iglnav localize``: every check of the inputs at once (the output name, the candidates, the map, the goal,
    the start pose), then :meth:`run` localizes and writes OUT (pose.json) and its picture OUT's stem + .png."""

    def __init__(self, map_dir: str, goal_inputs: tuple, init: Optional[str], out: str, candidates: int):
        from pathlib import Path

        from iglnav_geo.data import load_pose_file
        from iglnav_geo.pipelines.localize_goal import map_paths

        self.map_dir, self.out = map_dir, Path(out)
        if self.out.suffix.lower() != ".json":
            raise ConfigError(f"output '{out}'", "--out", "a .json file name")
        if candidates < 1:
            raise ConfigError(f"--candidates {candidates}", "--candidates", ">= 1")
        paths = map_paths(map_dir)
        self.goal = read_goal(*goal_inputs)
        self.T0 = load_pose_file(init) if init is not None else None
        if self.T0 is None and not paths["embedding"].is_file():
            raise ConfigError("no --init and the map has no embedding.npz for the coarse search",
                              str(paths["embedding"]), "--init POSE or a map folder written by `iglnav map`")

    def run(self, cfg, progress: Optional[Callable] = None, rerun: Optional[str] = None) -> dict:
        from iglnav_geo.data.images import write_color
        from iglnav_geo.io_utils import atomic_write_json
        from iglnav_geo.pipelines.localize_goal import run
        from iglnav_geo.pipelines.plots import pose_picture

        rr_log = None
        if rerun is not None:
            from iglnav_geo.rerun_log import RerunLog

            rr_log = RerunLog(rerun)
        try:
            res, pic = run(self.map_dir, self.goal, self.T0, cfg, progress, rerun_log=rr_log)
        finally:
            if rr_log is not None:
                rr_log.close()
        pic_p = self.out.with_suffix(".png")
        res["picture"] = str(pic_p) if pic is not None else None
        if pic is not None:
            write_color(pic_p, pose_picture(pic, res))
        atomic_write_json(self.out, res)
        return res


def localize_config(fine: dict, candidates: int, file_cfg, config_file: Optional[str], given: set):
    """The LocalizeConfig ``iglnav localize`` runs: ``fine`` ({matcher, polish}) and ``candidates`` over the
    --config file's (``file_cfg``; options in ``given`` win)."""
    from iglnav_geo.config import config_from_dict
    from iglnav_geo.localize.coarse import CoarseConfig
    from iglnav_geo.localize.fine import FineConfig
    from iglnav_geo.pipelines.localize_goal import LocalizeConfig

    cfg = LocalizeConfig(max_candidates=candidates)
    if file_cfg is not None:
        try:  # the nested dicts are typed configs too: unknown keys and bad values are named with the file
            FineConfig.from_dict(file_cfg.fine, "fine")  # an earlier flat key is named with where it moved
            config_from_dict(CoarseConfig, file_cfg.coarse, "coarse").validate()
        except ConfigError as e:
            raise ConfigError(e.what, f"{config_file}, key '{e.where}'", e.expected) from None
        fine = {**file_cfg.fine, **{k: v for k, v in fine.items() if k in given}}
        cfg = LocalizeConfig(fine=file_cfg.fine, coarse=file_cfg.coarse, coarse_weights=file_cfg.coarse_weights,
                             max_candidates=candidates if "candidates" in given else file_cfg.max_candidates)
    cfg.fine = FineConfig.from_dict(fine, "fine").to_dict()
    return cfg

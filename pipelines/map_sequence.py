"""Runner: map an RGB-D sequence into ``DIR/map.ply``, ``embedding.npz``, ``trajectory.txt``, ``summary.json``.

Steps (kiss-icp style, the core object is :class:`iglnav_geo.gaussians.map.GaussianMap`):
  open the dataset -> pick frames (by the dataset's own frame numbers) -> check a resumed map was made the same
  way (voxel, stride, predictor, embedding, dataset) -> load the predictor -> poses (ground truth or KISS-ICP;
  frames its tracking reports lost are skipped unless ``keep_lost``) -> integrate frame by frame -> save the map,
  the embedding, the trajectory (a resumed map's frames, then the new ones), the resolved config and the summary.
"""
from __future__ import annotations

import resource
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Union

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.errors import ConfigError, DataError, Hint
from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig


@dataclass
class MapSequenceConfig(ConfigBase):
    frames: str = ""             # frames mapped, START:STOP:STEP (empty: all)
    poses: str = "gt"            # where the poses come from: "gt" (the data's) | "kiss-icp" | "slam"
    format: Optional[str] = None  # dataset format override (auto-detected when None)
    resume: Optional[str] = None  # a map directory to continue from
    keep_lost: bool = False      # fuse frames that odometry reports lost (default: skip them)
    reader: dict = field(default_factory=dict)  # reader options (7-Scenes: registration, calibration, ground_truth)
    map: GaussianMapConfig = field(default_factory=GaussianMapConfig)  # the map's settings
    polish_epochs: int = 0       # appearance: passes of the photometric polish after mapping (0: none)
    polish_frames: int = 20      # at most this many fused frames (evenly spaced) kept in memory for the polish


def peak_rss_mb() -> float:
    """Peak resident memory of this process (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def select_frames(ds, frames: str):
    """The frames whose own numbers ``START:STOP:STEP`` selects (a gap selects nothing; nothing shifts)."""
    from iglnav_geo.data.selection import parse_slice

    view = ds.by_number(parse_slice(frames or None))
    if len(view) == 0:
        nums = ds.frame_numbers()
        raise ConfigError(f"frame range '{frames}' selects no frames", "frames",
                          f"frame numbers of the dataset ({len(ds)} frames, numbered {nums.min()}..{nums.max()}"
                          + (f", gaps {ds.gaps()[:3]}" if ds.gaps() else "") + ")", hint=Hint("frames"))
    return view


# what a resumed map must share with the new frames: (config key path, what to call it)
RESUME_KEYS = (("voxel_size", "voxel size (voxel_size)"), ("stride", "stride (stride)"),
               ("weights", "predictor weights (weights)"),
               ("embedding.cell_size", "embedding cell (embedding.cell_size)"),
               ("embedding.z_bin", "embedding height bin (embedding.z_bin)"))


def resume_settings(map_dir: Union[str, Path]) -> dict:
    """What a saved map was made with: ``{"map": GaussianMapConfig dict, "data": path | None, "format": str |
    None, "trajectory": path | None}``, from its ``config.json`` (written by :func:`run`) or, for maps saved by
    :meth:`GaussianMap.save` alone, the config inside ``map_state.npz`` (the dataset is then unknown)."""
    import json

    d = Path(map_dir)
    if not (d / "map.ply").is_file():
        raise DataError("map to resume not found", str(d / "map.ply"), "a map folder written by iglnav map")
    cfg_file, state_file = d / "config.json", d / "map_state.npz"
    out = {"map": None, "data": None, "format": None, "source": None,
           "trajectory": d / "trajectory.txt" if (d / "trajectory.txt").is_file() else None}
    if cfg_file.is_file():
        try:
            c = json.loads(cfg_file.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise DataError(f"resumed map's config is not JSON ({e})", str(cfg_file), "the config iglnav map wrote") \
                from None
        out.update(map=c.get("map"), data=c.get("data"), format=c.get("data_format"), source=str(cfg_file))
    elif state_file.is_file():
        with np.load(state_file) as z:
            if "config" in z.files:
                out.update(map=json.loads(str(z["config"])), source=str(state_file))
    return out


def _norm_weights(w) -> Optional[str]:
    if w is None or str(w).lower() == "none":
        return None
    if w == "default":
        from iglnav_geo.networks.gaussian_predictor import DEFAULT_WEIGHTS

        return str(DEFAULT_WEIGHTS.resolve()) if DEFAULT_WEIGHTS.is_file() else None
    return str(Path(w).resolve())


def check_resume(saved: dict, data: Union[str, Path], ds, map_config: GaussianMapConfig) -> list[str]:
    """Refuse to continue a map with frames it would not fuse consistently: another voxel size, stride, predictor,
    embedding grid, dataset format or dataset folder (each names the mismatch). Returns what could not be
    checked (a map without ``config.json`` does not say which dataset it came from)."""
    unchecked = []
    where = saved["source"] or "the resumed map"
    old = saved["map"]
    if old is None:
        unchecked.append("map settings")
    else:
        new = map_config.to_dict()
        for key, name in RESUME_KEYS:
            a, b = old, new
            for k in key.split("."):
                a, b = (a or {}).get(k), (b or {}).get(k)
            if key == "weights":
                a, b = _norm_weights(a), _norm_weights(b)
            same = (a == b) if not isinstance(a, float) else (b is not None and abs(a - float(b)) < 1e-9)
            if not same:
                raise ConfigError(f"the map to resume was made with {name} {a if a is not None else 'none'}, this run "
                                  f"asks for {b if b is not None else 'none'}", where,
                                  f"the same {name.split(' (')[0]} as the resumed map (or a new map)")
    if saved["data"] is None:
        unchecked.append("dataset")
    else:
        if saved["format"] is not None and saved["format"] != ds.format:
            raise ConfigError(f"the map to resume was made from {saved['format']} data, this run reads {ds.format} "
                              f"data ({data})", where, "frames of the same dataset as the resumed map")
        if Path(saved["data"]).resolve() != Path(data).resolve():
            raise ConfigError(f"the map to resume was made from {saved['data']}, this run reads {data}", where,
                              "frames of the same dataset folder as the resumed map (its world frame)")
    return unchecked


def sequence_poses(view, method: str) -> tuple[np.ndarray, Optional[dict], np.ndarray]:
    """``(N, 4, 4)`` camera-to-world poses of the selected frames, (for odometry) its report - tracking health
    (ok / degraded / lost frames and stretches - never silent), seconds per frame, ATE against ground truth if any -
    and the ``(N,)`` mask of frames tracking reports lost."""
    if method == "gt":
        if not view.has_poses:
            raise DataError("the dataset has no poses", "DATA", "a dataset with poses, or poses from odometry",
                            hint=Hint("poses", "slam"))
        return np.asarray(view.poses(), np.float64), None, np.zeros(len(view), bool)
    if method in ("kiss-icp", "slam"):
        try:
            from iglnav_geo.odometry import run_odometry
        except ImportError:
            raise ConfigError("KISS-ICP odometry is not available in this build", "poses", hint=Hint("poses", "gt"),
                              expected="gt (iglnav_geo.odometry.run_odometry is missing)") from None
        # anchored at the first ground-truth pose when there is one (the map then lives in the dataset's z-up
        # world); otherwise the first camera is the world and the map's "auto" alignment finds gravity
        res = run_odometry(view, method=method, align_first_to="gt" if view.has_poses else None)
        poses = np.asarray(res.poses, np.float64)
        report = {"method": method, "seconds_per_frame": float(res.seconds_per_frame), **res.health_summary()}
        if res.slam is not None:
            report.update(keyframes=len(res.slam["keyframes"]), loop_closures=len(res.slam["loop_closures"]))
        if view.has_poses:
            from iglnav_geo.odometry import ate_rmse

            report["ate_rmse_m"] = ate_rmse(poses, np.asarray(view.poses(), np.float64))
        return poses, report, np.asarray(res.status) == "lost"
    raise ConfigError(f"unknown pose source '{method}'", "poses", "gt, slam or kiss-icp", hint=Hint("poses"))


def _rerun_log(path: Optional[str]):
    if path is None:
        return None
    from iglnav_geo.rerun_log import RerunLog

    return RerunLog(path)


def _log_frame(rr_log, k: int, frame, gmap, path_xyz: np.ndarray, last: bool, map_every: int = 10) -> None:
    """One mapped frame in the rerun log: its images and pose, the path so far, the map every ``map_every``."""
    rr_log.set_step(k)
    rr_log.frame(frame)
    rr_log.trajectory(path_xyz)
    if k % map_every == 0 or last:
        rr_log.gaussians(gmap.gaussians())
    rr_log.scalar("gaussians", len(gmap))


def run(data: Union[str, Path], out: Union[str, Path], config: Optional[MapSequenceConfig] = None,
        progress: Optional[Callable] = None, rerun: Optional[str] = None) -> dict:
    """Map ``data`` into ``out``; returns the summary (also written as ``out/summary.json``), and writes
    ``out/preview.png`` (top view of the map with the camera path). With ``rerun`` (a ``.rrd`` path), each frame,
    the growing map and the trajectory are logged for the rerun viewer."""
    from iglnav_geo.data import open_dataset
    from iglnav_geo.io_utils import atomic_write_json

    cfg = config or MapSequenceConfig()
    t_start = time.perf_counter()
    if cfg.map.torch_threads:
        import torch

        torch.set_num_threads(cfg.map.torch_threads)  # per-frame tensors are small: threads only add sync cost
    ds = open_dataset(data, format=cfg.format, **cfg.reader)
    view = select_frames(ds, cfg.frames)
    saved = resume_settings(cfg.resume) if cfg.resume else None
    unchecked = check_resume(saved, data, ds, cfg.map) if saved else []
    gmap = GaussianMap.load(cfg.resume, cfg.map) if cfg.resume else GaussianMap(cfg.map)
    gaussians_before = len(gmap)
    gmap.load_predictor()  # load the weights now: a bad file fails before any odometry or mapping
    poses, odometry, lost = sequence_poses(view, cfg.poses)
    skip = np.zeros_like(lost) if cfg.keep_lost else lost
    keep = _frames_kept(skip, cfg, data, len(view))
    frame_times, polish_frames = _integrate(gmap, view, poses, keep, _polish_at(cfg, keep), progress, rerun)
    polish = _polish(gmap, polish_frames, cfg.polish_epochs)
    out = Path(out)
    paths = gmap.save(out)
    from iglnav_geo.pipelines.plots import map_preview

    map_preview(gmap.gaussians(), out / "preview.png", cam_poses=poses[keep],
                spacing_m=gmap.config.voxel_size)
    frames_in_map = _write_trajectory(out / "trajectory.txt", view, poses, keep, saved)
    _write_config(out / "config.json", data, ds, cfg, gmap)
    seconds = time.perf_counter() - t_start
    emb = gmap.embedding()
    nums = view.frame_numbers()
    summary = {
        "frames": len(keep),
        "frames_in_map": frames_in_map,
        "skipped_lost": int(skip.sum()),
        "skipped_lost_frames": [int(n) for n in nums[skip]],
        "gaussians": len(gmap),
        "resumed_from": cfg.resume,
        "gaussians_before": gaussians_before,
        "resume_unchecked": unchecked,
        "seconds": seconds,
        "seconds_per_frame": float(np.mean(frame_times)),
        "median_integrate_seconds": float(np.median(frame_times)),
        "peak_rss_mb": peak_rss_mb(),
        "poses": cfg.poses,
        "odometry": odometry,
        "predictor": "trained" if getattr(gmap.predictor, "trained", False) else "untrained",
        "voxel_size": gmap.config.voxel_size,
        "stride": gmap.config.stride,
        "embedding_shape": list(emb["features"].shape),
        "alignment": gmap.align_info,
        "stats": dict(gmap.stats),
        "polish": polish,
        "files": {k: str(v) for k, v in paths.items()} | {"trajectory": str(out / "trajectory.txt"),
                                                                    "preview": str(out / "preview.png")},
    }
    atomic_write_json(out / "summary.json", summary)
    return summary


def _frames_kept(skip: np.ndarray, cfg: MapSequenceConfig, data, n: int) -> np.ndarray:
    """The indices of the selected frames that are mapped (not ``skip``); refuses a run that maps none of the
    ``n`` and the polish options out of range."""
    keep = np.flatnonzero(~skip)
    if len(keep) == 0:
        raise DataError(f"odometry lost track on all {n} selected frames", str(data),
                        "frames that track", hint=Hint("keep_lost"))
    if cfg.polish_epochs < 0 or cfg.polish_frames < 1:
        bad = "polish_epochs" if cfg.polish_epochs < 0 else "polish_frames"
        raise ConfigError(f"map option {bad} is {getattr(cfg, bad)}", bad,
                          ">= 0 epochs" if bad == "polish_epochs" else ">= 1 frame")
    return keep


def _polish_at(cfg: MapSequenceConfig, keep: np.ndarray) -> set:
    """The frames kept in memory for the polish: at most ``cfg.polish_frames`` of ``keep``, evenly spaced (none
    without a polish)."""
    if not cfg.polish_epochs:
        return set()
    return {int(i) for i in keep[np.unique(np.linspace(0, len(keep) - 1, min(cfg.polish_frames, len(keep)))
                                           .round().astype(int))]}


def _integrate(gmap: GaussianMap, view, poses: np.ndarray, keep: np.ndarray, polish_at: set,
               progress: Optional[Callable], rerun: Optional[str]) -> tuple[list, list]:
    """Fuse the ``keep`` frames of ``view`` at ``poses`` into ``gmap`` (each logged to the rerun file ``rerun``):
    the seconds of each integration, and the frames of ``polish_at``."""
    polish_frames = []
    frame_times = []
    it = keep
    if progress is not None:
        it = progress(it, total=len(keep), desc="mapping")
    rr_log = _rerun_log(rerun)
    try:
        for k, i in enumerate(it):
            frame = view[int(i)]
            frame.T_world_cam = poses[i]
            t0 = time.perf_counter()
            gmap.integrate(frame)
            frame_times.append(time.perf_counter() - t0)
            if int(i) in polish_at:
                polish_frames.append(frame)
            if rr_log is not None:
                _log_frame(rr_log, k, frame, gmap, poses[keep[:k + 1], :3, 3], last=k == len(keep) - 1)
    finally:
        if rr_log is not None:
            rr_log.close()
    return frame_times, polish_frames


def _polish(gmap: GaussianMap, frames: list, epochs: int) -> Optional[dict]:
    """The photometric polish of ``gmap`` on ``frames`` (its report and how many frames), None without frames."""
    if not frames:
        return None
    from iglnav_geo.gaussians.appearance import polish_colours

    return {**polish_colours(gmap, frames, epochs=epochs), "frames": len(frames)}


def _write_config(path: Path, data, ds, cfg: MapSequenceConfig, gmap: GaussianMap) -> None:
    """The resolved config: the dataset (folder, format, its frame in the map's world), the run's options and the
    map's own settings."""
    from iglnav_geo.io_utils import atomic_write_json

    resolved = {"data": str(Path(data).resolve()), "data_format": ds.format,
                # the map's world from the dataset's (readers gravity-align some): render --pose-frame dataset
                "T_world_dataset": ds.meta.get("T_world_dataset", np.eye(4).tolist()),
                **cfg.to_dict(), "map": gmap.config.to_dict()}
    atomic_write_json(path, resolved)


def _write_trajectory(path: Path, view, poses: np.ndarray, keep: np.ndarray, saved: Optional[dict]) -> int:
    """The mapped frames' TUM trajectory, after a resumed map's own frames; returns how many frames it holds."""
    from iglnav_geo.data import write_tum_trajectory

    ts_all, poses_all = view.timestamps()[keep], poses[keep]
    if saved and saved["trajectory"] is not None:  # the resumed map's frames first, then the new ones
        from iglnav_geo.data.poses import read_tum_trajectory

        ts_old, poses_old = read_tum_trajectory(saved["trajectory"])
        ts_all, poses_all = np.concatenate([ts_old, ts_all]), np.concatenate([poses_old, poses_all])
    write_tum_trajectory(path, ts_all, poses_all)
    return len(ts_all)

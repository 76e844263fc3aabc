"""Runner: localize one goal photo in a saved map -> ``pose.json`` + ``pose.png``.

Steps: load the map (``map.ply``; ``embedding.npz`` for the coarse stage) -> starting poses (``T_init``, or the
coarse search's candidates, best first) -> the fine stage from each start until one is localized -> the result
(status, pose, confidence, coarse candidates tried, per-iteration match / inlier counts, timings, resolved config)
and the picture (goal photo | render at the found pose, inlier matches drawn).
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional, Union

import numpy as np

from iglnav_geo.errors import DataError
from iglnav_geo.localize.types import GoalImage


@dataclass
class LocalizeConfig:
    fine: dict = field(default_factory=dict)      # FineConfig fields (nested by step: FineConfig.from_dict)
    coarse: dict = field(default_factory=dict)    # CoarseConfig fields
    coarse_weights: Optional[str] = "default"
    max_candidates: int = 3                      # candidates the fine stage tries per coarse search, best first
    candidates: dict = field(default_factory=dict)  # CandidateConfig fields (how the candidates are tried)


def map_paths(map_dir: Union[str, Path]) -> dict:
    """``{"ply", "embedding", "config"}`` of a map folder; a :class:`DataError` without ``map.ply``."""
    mp = Path(map_dir)
    ply = mp / "map.ply"
    if not mp.is_dir() or not ply.is_file():
        raise DataError("map folder has no map.ply", str(mp), "a folder written by `iglnav map` (map.ply, "
                                                               "embedding.npz)")
    return {"ply": ply, "embedding": mp / "embedding.npz", "config": mp / "config.json"}


def coarse_localizer(paths: dict, cfg: LocalizeConfig):
    """The map's :class:`~iglnav_geo.localize.coarse.CoarseLocalizer` and its embedding (the map's own predictor
    weights from its ``config.json``); a :class:`DataError` without ``embedding.npz``."""
    from iglnav_geo.gaussians.embedding import load_embedding
    from iglnav_geo.localize.coarse import CoarseConfig, CoarseLocalizer

    if not paths["embedding"].is_file():
        raise DataError("map folder has no embedding.npz (needed without --init)", str(paths["embedding"]),
                        "a folder written by `iglnav map`, or --init POSE")
    pred = None
    if paths["config"].is_file():
        pred = json.loads(paths["config"].read_text()).get("map", {}).get("weights")
    loc = CoarseLocalizer(CoarseConfig.from_dict({"predictor_weights": pred, **cfg.coarse}, "coarse"),
                          weights=cfg.coarse_weights)
    return loc, load_embedding(paths["embedding"])


def coarse_summary(runs: list) -> Optional[dict]:
    """pose.json's ``coarse``: the first search's candidates and seconds, and each search that ran."""
    if not runs:
        return None
    rows = [{"search": name, "candidates": [c.to_dict() for c in r.candidates], "seconds": r.seconds}
            for name, r in runs]
    return {"candidates": rows[0]["candidates"], "seconds": float(sum(r["seconds"] for r in rows)),
            "searches": rows}


def run(map_dir: Union[str, Path], goal: GoalImage, T_init: Optional[np.ndarray] = None,
        config: Optional[LocalizeConfig] = None, progress=None, rerun_log=None) -> tuple[dict, Optional[np.ndarray]]:
    """Localize ``goal`` in the map; returns ``(result dict for pose.json, picture (H, W2, 3) uint8 or None)``.
    ``rerun_log`` (a :class:`~iglnav_geo.rerun_log.RerunLog`) receives the map, the coarse activation, each start
    tried (``world/goal/start``, one step each) and the goal camera at the pose found (``world/goal/camera``)."""
    from iglnav_geo.gaussians.ply import load_ply
    from iglnav_geo.localize.candidates import (CandidateConfig, localize_candidates, localize_searches,
                                             searches_for)
    from iglnav_geo.localize.fine import FineConfig, FineLocalizer

    cfg = config or LocalizeConfig()
    fcfg = FineConfig.from_dict(cfg.fine, "fine")
    t0 = time.perf_counter()
    paths = map_paths(map_dir)
    g = load_ply(paths["ply"])
    if len(g) == 0:
        raise DataError("map has no Gaussians", str(paths["ply"]), "a map with at least one Gaussian")
    t_load = time.perf_counter() - t0
    searches = None
    if T_init is None:
        cloc, emb = coarse_localizer(paths, cfg)
        searches = searches_for(cloc, emb, goal, g)
    if rerun_log is not None:
        rerun_log.set_step(0)
        rerun_log.gaussians(g)
    loc = FineLocalizer(g, fcfg)

    def on_try(k, T0, res):
        if rerun_log is not None and goal.camera is not None:
            rerun_log.set_step(k)
            rerun_log.camera("world/goal/start", goal.camera, T0, color=(120, 120, 255))
            rerun_log.scalar("fine/confidence", res.confidence)

    ccfg = CandidateConfig(**{"max_candidates": cfg.max_candidates, **cfg.candidates,
                              **({"geometry": False} if T_init is not None else {})})
    t_fine = time.perf_counter()
    coarse = None
    if searches is None:
        best, tried = localize_candidates(loc, goal, [np.asarray(T_init, np.float64)], ccfg, on_try)
    else:
        found = localize_searches(loc, goal, searches, ccfg, on_try)
        best, tried, coarse = found.best, found.tried, coarse_summary(found.runs)
        if rerun_log is not None and coarse is not None:
            rerun_log.activation(np.asarray(found.runs[0][1].bev_score))
    t_fine = time.perf_counter() - t_fine - (0.0 if coarse is None else coarse["seconds"])
    out = {"status": best.status if best else "not_localized",
           "reason": (best.reason if best else "the coarse search gave no candidate"),
           "T_world_cam": None if best is None else np.asarray(best.T_world_cam).tolist(),
           "confidence": 0.0 if best is None else best.confidence,
           "camera": None if best is None else best.info.get("camera"),
           "init": "given" if T_init is not None else "coarse",
           "coarse": None if coarse is None else {**coarse, "tried": tried},
           "candidates_tried": tried,
           "iterations": [] if best is None else [r.to_dict() for r in best.iterations],
           "baseline": None if best is None else {k: v for k, v in (best.info.get("baseline") or {}).items()},
           "dense": None if best is None else best.info.get("icp"),
           "T_matching": None if best is None else best.info.get("T_matching"),
           "timings": {"load_s": t_load, "coarse_s": None if coarse is None else coarse["seconds"],
                       "fine_s": t_fine, "total_s": time.perf_counter() - t0},
           "map": str(paths["ply"]), "goal": goal.name,
           "config": {**asdict(cfg), "fine": fcfg.to_dict()}}
    pic = None if best is None else match_picture(goal.rgb, best.info.get("last_render"))
    if rerun_log is not None and out["T_world_cam"] is not None and (out["camera"] or goal.camera) is not None:
        from iglnav_geo.geometry.camera import Camera

        cam = goal.camera if goal.camera is not None else Camera(**{k: out["camera"][k] for k in
                                                                     ("width", "height", "fx", "fy", "cx", "cy")})
        rerun_log.goal(cam, np.asarray(out["T_world_cam"]), goal.rgb)
    return out, pic


def match_picture(goal_rgb: np.ndarray, last: Optional[dict], max_lines: int = 150) -> Optional[np.ndarray]:
    """Goal photo | render at the final estimate (the goal's size), the inlier matches as lines."""
    import cv2

    if not last:
        return None
    h, w = goal_rgb.shape[:2]
    r = cv2.resize(last["rgb"], (w, h), interpolation=cv2.INTER_LINEAR)
    pic = np.ascontiguousarray(np.concatenate([goal_rgb, r], 1))
    s = 1.0 / float(last.get("scale", 1.0))
    inl = last.get("inliers")
    ua, ub = np.asarray(last["uv_goal"]), np.asarray(last["uv_render"])
    if inl is not None and len(inl) == len(ua):
        ua, ub = ua[inl], ub[inl]
    rng = np.random.default_rng(0)
    idx = np.arange(len(ua)) if len(ua) <= max_lines else rng.choice(len(ua), max_lines, replace=False)
    for i in idx:
        a = tuple(int(round(v)) for v in (ua[i] + 0.5) * s - 0.5)
        b = tuple(int(round(v)) for v in (ub[i] + 0.5) * s - 0.5)
        col = tuple(int(c) for c in rng.integers(64, 256, 3))
        cv2.line(pic, a, (b[0] + w, b[1]), col, 1, cv2.LINE_AA)
        cv2.circle(pic, a, 2, col, -1)
        cv2.circle(pic, (b[0] + w, b[1]), 2, col, -1)
    return pic

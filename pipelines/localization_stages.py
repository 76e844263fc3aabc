"""Localization stages that more than one runner composes: ``coarse`` (the evaluation's coarse stage, and the first
half of its ``full`` stage). A stage is ``fn(ctx, goal, T_true, options) -> dict`` as
:mod:`iglnav_geo.pipelines.eval_localization` describes; this module imports no runner, so every runner can
import it at its top.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from iglnav_geo.config import config_from_dict
from iglnav_geo.localize.types import GoalImage

if TYPE_CHECKING:
    from iglnav_geo.pipelines.eval_localization import MapContext


def coarse_localizer(ctx: MapContext, options: dict):
    """The run's :class:`~iglnav_geo.localize.coarse.CoarseLocalizer` (made on first use, kept in ``ctx.cache``
    between goals)."""
    from iglnav_geo.localize.coarse import CoarseConfig, CoarseLocalizer

    loc = ctx.cache.get("coarse")
    if loc is None:
        cfg = config_from_dict(CoarseConfig, options.get("coarse", {}), "coarse options")
        loc = CoarseLocalizer(cfg, weights=options.get("coarse_weights", "default"), predictor=ctx.predictor)
        ctx.cache["coarse"] = loc
    return loc


def coarse_stage(ctx: MapContext, goal: GoalImage, T_true: np.ndarray, options: dict) -> dict:
    """The coarse search (:func:`coarse_localizer`) on the map's embedding, and for a goal without depth on the
    map's Gaussians too (built on first use): its best candidate, every candidate best first, score and angles."""
    loc = coarse_localizer(ctx, options)
    res = loc.search(ctx.embedding, goal, gaussians=ctx.gaussians)   # the map: only a goal without depth needs it
    if not res.candidates:
        return {"T_world_cam": None, "candidates": [], "status": "no_candidate", "seconds": res.seconds}
    c0 = res.candidates[0]
    return {"T_world_cam": c0.T_world_cam, "candidates": [c.T_world_cam for c in res.candidates],
            "status": "ok", "score": c0.score, "pitch_deg": math.degrees(c0.pitch), "yaw_deg": math.degrees(c0.yaw),
            "seconds": res.seconds, "coarse_info": {k: res.info[k] for k in ("goal_kind", "hfov_hypotheses_deg",
                                                                            "kernels", "grid_shape")}}

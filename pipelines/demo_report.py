"""``runs/demo/report.html``: what the demo did, as one self-contained page (see :mod:`.report`).

Opens with the plain summary ``iglnav demo`` prints; then the goal photo, the agent's final view, the render from
the map at the estimated goal pose, the top-down map at the page's width (its legend readable), the agent's
bird's-eye view at a few moments (captions name what is drawn), the metrics with their units and the timings per
stage.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Optional, Sequence

import numpy as np

from iglnav_geo.pipelines.report import Report


def write_demo_report(path: Path, *, summary: Mapping, episode_row: Mapping, timings: Mapping[str, float],
                      goal_rgb: np.ndarray, final_rgb: Optional[np.ndarray], topdown_rgb: np.ndarray,
                      goal_render_rgb: Optional[np.ndarray] = None, render_caption: str = "",
                      snapshots: Sequence[tuple[str, np.ndarray]] = (), mapping: Optional[Mapping] = None,
                      localization: Optional[Mapping] = None, config: Optional[Mapping] = None,
                      summary_lines: Sequence[str] = ()) -> Path:
    agent = summary.get("agent", "?")
    rep = Report(f"iglnav demo: {agent} agent, {summary.get('protocol', '?')}",
                 f"scene {config.get('scene') if config else '?'}, seed {config.get('seed') if config else '?'}")
    if summary_lines:
        sm = rep.section("Summary")
        for line in summary_lines:
            sm.text(line, cls="summary")
    s = rep.section("Goal and outcome")
    s.image(goal_rgb, f"goal photo ({goal_rgb.shape[1]}x{goal_rgb.shape[0]})")
    if final_rgb is not None:
        s.image(final_rgb, "the agent's final view")
    if goal_render_rgb is not None:
        s.image(goal_render_rgb, render_caption or "render from the map at the estimated goal pose")
    keys = ("success", "spl", "steps", "distance_to_goal", "geodesic_distance", "path_length", "difficulty",
            "path_type", "fov_split", "stopped", "agent_pose")
    s.table({k: episode_row[k] for k in keys if k in episode_row})
    m = rep.section("Map (bird's-eye view)")
    m.image(topdown_rgb, "top-down map: the simulator's grid with the shortest and the agent's path, and the "
                         "Gaussian map from above (legend and 1 m scale bar under the panels)", size="wide")
    if snapshots:
        a = rep.section("The agent's bird's-eye view during the run (its own map over the simulator's grid)")
        for caption, img in snapshots:
            a.image(img, caption, size="small")
    if localization:
        rep.section("Goal localization").table(dict(localization))
    if mapping:
        rep.section("Gaussian map").table({k: v for k, v in mapping.items() if not isinstance(v, (dict, list))})
    rep.section("Metrics (summary)").table({k: v for k, v in summary.items() if not isinstance(v, (dict, list))})
    rep.section("Timings per stage").table([{"stage": k.removesuffix("_s"), "seconds": float(v)}
                                            for k, v in timings.items()], columns=("stage", "seconds"),
                                           pretty=False)
    if config:
        rep.section("Configuration").table({k: v for k, v in config.items() if not isinstance(v, (dict, list))})
    return rep.write(path)

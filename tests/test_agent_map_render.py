"""The agent's own Gaussian map at the true goal pose (pipelines/agent_map_render.py): with the agent's map stride
(IglConfig.map_stride, 2) its render matches the goal photo on the right pixels and a 2D-3D pose on the lifted
points lands near the goal; with the map's default stride 4 the same 320x240 HFOV-120 frames give a render whose
few inliers are mostly wrong. Tuning apartment 7, one free-view-wide goal, the map ending 1 m before it."""
from __future__ import annotations

import pytest


@pytest.mark.slow
def test_agent_stride_makes_the_goal_render_matchable():
    from iglnav_geo.navigate.igl import IglConfig
    from iglnav_geo.pipelines.agent_map_render import run

    dense = run("builtin:apartment-7", "freeview-wide", 1, seed=7, map_options={"stride": IglConfig().map_stride})
    sparse = run("builtin:apartment-7", "freeview-wide", 1, seed=7, map_options={"stride": 4})
    d, s = dense["rows"][0], sparse["rows"][0]
    assert d["inliers"] >= 40 and d["inliers"] >= 3 * s["inliers"], (d, s)
    assert d["offset_px"] < 4.0, d          # true matches sit within a few pixels of their own pixel
    assert d["pnp_cm"] is not None and d["pnp_cm"] < 6.0, d
    assert s["pnp_cm"] is None or s["pnp_cm"] > d["pnp_cm"], (d, s)

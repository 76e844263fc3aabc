"""The embedded RGB-D simulator: scenes, sensor, navigable grid, motion, protocols, episodes. Running and scoring
agents through episodes is a composition: :mod:`iglnav_geo.pipelines.run_episodes`.

Light at import (numpy only): Open3D, scikit-fmm and numba are imported inside the functions that use them.
"""
from iglnav_geo.sim.protocols import PROTOCOLS, ActuationNoise, Protocol, get_protocol  # noqa: F401
from iglnav_geo.sim.scenes import Scene, load_scene  # noqa: F401


def __getattr__(name):  # lazy re-exports of the heavier modules
    import importlib

    where = {"Sensor": "sensor", "render_rgbd": "sensor", "render_frame": "sensor",
             "NavGrid": "navigable", "build_navgrid": "navigable", "GeodesicField": "navigable",
             "Simulator": "motion", "AgentState": "motion",
             "Episode": "episodes", "EpisodeSet": "episodes", "load_episodes": "episodes",
             "save_episodes": "episodes", "generate_episodes": "episodes"}
    if name in where:
        return getattr(importlib.import_module(f"iglnav_geo.sim.{where[name]}"), name)
    raise AttributeError(name)

"""Navigation: the agent interface and registry (agents), BEV occupancy, frontiers, the FMM planner, the shared
navigator core, and the agents igl / frontier / match-only (igl)."""
from iglnav_geo.navigate.agents import (  # noqa: F401
    AGENTS,
    Agent,
    EpisodeGoal,
    Observation,
    agent_names,
    make_agent,
    register_agent,
)

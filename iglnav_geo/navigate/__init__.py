"""Navigation: the agent interface and agents (oracle, random; later occupancy, frontiers, planner, IGL agent)."""
from iglnav_geo.navigate.agents import (  # noqa: F401
    AGENTS,
    Agent,
    EpisodeGoal,
    Observation,
    agent_names,
    make_agent,
    register_agent,
)

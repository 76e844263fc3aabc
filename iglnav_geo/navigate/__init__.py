"""Navigation: the agent interface and registry (agents), the discrete actions (actions), the navigable grid and
geodesic distance (grid), BEV occupancy, frontiers, the FMM planner, the shared navigator core, the coarse search
as the agents use it (search), the goal estimator (goal), and the agents explore / frontier / igl / match-only with
their phase machine (igl)."""
from iglnav_geo.navigate.agents import (  # noqa: F401
    AGENTS,
    Agent,
    EpisodeGoal,
    Observation,
    agent_names,
    make_agent,
    register_agent,
)

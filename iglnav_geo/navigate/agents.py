"""The one :class:`Agent` interface every navigator implements, the oracle and the random baseline, and the
agent registry (name -> factory) that the ``navigate`` command's agent option reads.

An agent gets ``reset(goal: EpisodeGoal)`` once per episode and ``act(obs: Observation) -> action`` every step;
actions are ``"move_forward"``, ``"turn_left"``, ``"turn_right"``, ``"stop"``. Only agents that declare
``privileged = True`` (the oracle) receive the goal position, the simulator's geodesic field and the agent state.

Register a new agent with ``register_agent("name", factory)``; ``factory(protocol, seed, **options) -> Agent``.
The agents igl, frontier, explore and match-only come from :mod:`iglnav_geo.navigate.igl` (their heavy stages
import when an episode first needs them).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional, Protocol as TypingProtocol, runtime_checkable

import numpy as np

from iglnav_geo.errors import ConfigError, Hint
from iglnav_geo.navigate.actions import ACTIONS, wrap_angle  # noqa: F401  (ACTIONS: part of this interface)
from iglnav_geo.navigate.grid import lookahead_waypoint
from iglnav_geo.navigate.igl import IglConfig, MatchOnlyAgent, make_explore, make_frontier, make_igl, make_match_only


@dataclass
class EpisodeGoal:
    """What an agent knows about the goal: the goal photo and its camera (intrinsics only), the protocol.

    ``privileged`` is filled only for privileged agents: ``goal_position (3,)``, ``goal_T_world_cam (4, 4)``,
    ``geodesic`` (a :class:`~iglnav_geo.sim.navigable.GeodesicField`), ``grid`` (the navigable grid).
    """

    rgb: np.ndarray  # (H, W, 3) uint8
    camera: object  # Camera of the goal photo (None: unknown, see hfov_hint)
    protocol: object  # sim.protocols.Protocol
    episode_id: str = ""
    privileged: dict = field(default_factory=dict)
    depth: Optional[np.ndarray] = None  # goal depth (metres, 0 invalid) when the user has one (run-robot)
    hfov_hint: Optional[float] = None   # radians, when ``camera`` is None (intrinsics unknown)


@dataclass
class Observation:
    frame: object  # RGBDFrame of the agent camera (pose attached: simulators know it; odometry may replace it)
    step: int
    collided: bool = False
    state: object = None  # AgentState, privileged agents only


@runtime_checkable
class Agent(TypingProtocol):
    privileged: bool

    def reset(self, goal: EpisodeGoal) -> None: ...

    def act(self, obs: Observation) -> str: ...


class OracleAgent:
    """Follows the geodesic path: the farthest point of the steepest-descent grid path (within ``lookahead_m``)
    that is in straight line of sight; turns when the heading error exceeds half a turn step; stops once inside
    the success distance (minus ``stop_margin_m``) measured as the protocol measures it."""

    privileged = True
    needs_frames = False  # the runner may skip rendering the agent camera

    def __init__(self, protocol, lookahead_m: float = 1.5, stop_margin_m: float = 0.1, **_):
        self.protocol = protocol
        self.lookahead = float(lookahead_m)
        self.margin = float(stop_margin_m)
        self.field = None
        self.goal = None
        self.history: list = []

    def reset(self, goal: EpisodeGoal) -> None:
        p = goal.privileged
        if "geodesic" not in p or "goal_position" not in p:
            raise ConfigError("the oracle needs privileged goal information", "OracleAgent.reset",
                              "an episode runner that fills EpisodeGoal.privileged")
        self.field = p["geodesic"]
        self.goal = np.asarray(p["goal_position"], dtype=np.float64)
        self.history = []

    def distance(self, xy: np.ndarray) -> float:
        if self.protocol.success_metric == "geodesic":
            return float(self.field.at(xy))
        return float(np.linalg.norm(np.asarray(xy)[:2] - self.goal[:2]))

    def waypoint(self, xy: np.ndarray) -> np.ndarray:
        wp = lookahead_waypoint(self.field, xy, self.lookahead)
        return self.goal[:2] if wp is None else wp

    def act(self, obs: Observation) -> str:
        a = self._act(obs)
        self.history.append(a)
        return a

    def _act(self, obs: Observation) -> str:
        s = obs.state
        xy = np.asarray(s.position, dtype=np.float64)[:2]
        sd = self.protocol.success_distance_m
        d_now = self.distance(xy)
        if d_now < sd - self.margin:
            return "stop"
        wp = self.waypoint(xy)
        d = wp - xy
        if np.linalg.norm(d) < 1e-6:
            return "stop" if d_now < sd else "move_forward"
        err = wrap_angle(math.atan2(d[1], d[0]) - s.yaw)
        if abs(err) > self.protocol.turn_angle / 2 + 1e-6:
            action = "turn_left" if err > 0 else "turn_right"
            # never dither: a left right left right pattern means the waypoint flips, go ahead instead
            h = self.history[-4:]
            if len(h) == 4 and set(h) == {"turn_left", "turn_right"} and h[0] != h[1] and h[1] != h[2]:
                action = "move_forward"
        else:
            action = "move_forward"
        if d_now < sd:
            # inside the radius: stop unless the next step gets clearly closer
            nxt = xy + self.protocol.forward_step_m * np.array([math.cos(s.yaw), math.sin(s.yaw)])
            if action != "move_forward" or self.distance(nxt) >= d_now - 0.05:
                return "stop"
        return action


class RandomAgent:
    """Uniformly random among move_forward / turn_left / turn_right (seeded); STOP with ``stop_prob``."""

    privileged = False
    needs_frames = False  # it never looks: the runner skips rendering (500-step episodes in seconds)

    def __init__(self, protocol, seed: int = 0, stop_prob: float = 0.0, **_):
        self.protocol = protocol
        self.rng = np.random.default_rng(seed)
        self.stop_prob = float(stop_prob)

    def reset(self, goal: EpisodeGoal) -> None:
        pass

    def act(self, obs: Observation) -> str:
        if self.stop_prob > 0 and self.rng.random() < self.stop_prob:
            return "stop"
        return ("move_forward", "turn_left", "turn_right")[int(self.rng.integers(3))]


AGENTS: dict[str, Callable] = {
    "oracle": lambda protocol, seed=0, **kw: OracleAgent(protocol, **kw),
    "random": lambda protocol, seed=0, **kw: RandomAgent(protocol, seed=seed, **kw),
    "igl": make_igl,
    "frontier": make_frontier,
    "match-only": make_match_only,
    "explore": make_explore,
}


def register_agent(name: str, factory: Callable) -> None:
    AGENTS[name] = factory


def agent_names() -> list[str]:
    return sorted(AGENTS)


def make_agent(name: str, protocol, seed: int = 0, **options):
    if name not in AGENTS:
        raise ConfigError(f"unknown agent '{name}'", "agent", f"one of {', '.join(agent_names())}", hint=Hint("agent"))
    return AGENTS[name](protocol, seed=seed, **options)


def check_agent_options(name: str, options: dict, where: str = "agent options") -> dict:
    """``options`` for :func:`make_agent` checked before any episode runs: for igl / frontier / explore the
    fields of :class:`~iglnav_geo.navigate.igl.IglConfig` (nested configs as dicts; unknown keys and wrong types
    refused by name), for the others the keyword arguments of the agent's constructor. Errors name ``where``."""
    import inspect

    if name in ("igl", "frontier", "explore"):
        from iglnav_geo.config import config_from_dict, validate_config

        try:
            validate_config(config_from_dict(IglConfig, options, "IglConfig"), "IglConfig")
        except ConfigError as e:
            key = (e.where or "").removeprefix("IglConfig").lstrip(".")
            raise ConfigError(e.what, f"{where}" + (f", key '{key}'" if key else ""), e.expected) from None
        return dict(options)
    cls = {"oracle": OracleAgent, "random": RandomAgent, "match-only": MatchOnlyAgent}.get(name)
    if cls is None:
        return dict(options)
    params = [p for p in inspect.signature(cls.__init__).parameters if p not in ("self", "protocol", "seed")]
    unknown = sorted(set(options) - set(params))
    if unknown:
        raise ConfigError(f"agent '{name}' has no option{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}",
                          where, f"options among {', '.join(params) or '(none)'}")
    return dict(options)

"""The navigator core the agents share: the occupancy map, frontier and target choice, FMM actions, recovery.

One step (``Navigator.observe`` then ``Navigator.step_towards`` / ``Navigator.explore``):
  1. the posed depth frame updates the BEV occupancy (``navigate.occupancy``);
  2. a collision after ``move_forward`` marks the cells in front of the agent as blocked (the depth may not see
     a low or thin obstacle); three collisions in a row start an escape (turn away 90 degrees, then go);
  3. the target (given by the agent: a coarse-search location, a goal estimate, else the nearest frontier) is
     planned to by Fast Marching; a target that cannot be reached, or one the agent makes no progress towards
     for ``no_progress_steps`` steps, is given up (a disc of ``give_up_m`` is blacklisted) and the next one taken.
The agent pose comes from the frame (``T_world_cam``, as the protocol's ``agent_pose`` declares): position = the
camera's XY, heading = its optical axis in the ground plane.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.navigate.frontiers import find_frontiers
from iglnav_geo.navigate.occupancy import OccupancyConfig, OccupancyMap
from iglnav_geo.navigate.planner import FMMPlanner, PlannerConfig, plan_grid, snap_to_open


@dataclass
class NavigatorConfig(ConfigBase):
    occupancy: OccupancyConfig = field(default_factory=OccupancyConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    frontier_min_cells: int = 6
    initial_spin: bool = True        # look around once at the start (360 degrees of turns)
    no_progress_steps: int = 30      # give a target up after this many steps ...
    no_progress_m: float = 0.25      # ... without getting this much closer to it
    give_up_m: float = 0.6           # radius blacklisted around a given-up target
    escape_after: int = 3            # collisions in a row before the escape manoeuvre
    unreachable_escapes: int = 3     # frontiers left but none reachable for a full turn: escape (turn 90 degrees,
    #                                  two steps) this many times, then count the map as explored (measured: an
    #                                  agent pressed into an obstacle's margin turned in place for 350 steps)


def pose_xy_yaw(T_world_cam: np.ndarray) -> tuple[np.ndarray, float]:
    T = np.asarray(T_world_cam, dtype=np.float64)
    return T[:2, 3].copy(), math.atan2(T[1, 2], T[0, 2])


class Navigator:
    def __init__(self, protocol, config: Optional[NavigatorConfig] = None):
        self.protocol = protocol
        self.config = config or NavigatorConfig()
        oc = self.config.occupancy
        oc.camera_height_m = protocol.camera_height_m
        oc.agent_height_m = protocol.agent_height_m
        self.occ = OccupancyMap(oc)
        self.blocked = np.zeros(self.occ.shape, dtype=bool)  # given-up targets (every kind)
        self.blocked_goals = np.zeros(self.occ.shape, dtype=bool)  # given-up targets other than frontiers
        self.xy = np.zeros(2)
        self.yaw = 0.0
        self.steps = 0
        self.collisions_in_row = 0
        self.queue: deque = deque()
        spin = int(round(2 * math.pi / protocol.turn_angle)) if self.config.initial_spin else 0
        self.queue.extend(["turn_left"] * spin)
        self.target: Optional[np.ndarray] = None
        self.target_kind = ""
        self._best_d = math.inf
        self._best_step = 0
        self.grid = None
        self.field = None
        self.events: list = []  # recovery decisions (step, what)
        self.last_action = ""
        self.trajectory: list = []
        self.no_frontier_steps = 0  # consecutive explore() calls that found no frontier at all (not given up)
        self.frontiers_left = True
        self.unreachable_steps = 0  # consecutive explore() calls with frontiers left but none reachable
        self.unreachable_escapes_done = 0
        self.frontier_prior: Optional[np.ndarray] = None  # (K, 2) world XY an agent believes the goal is near
        self.frontier_prior_weight = 0.0  # metres of path a metre closer to the prior is worth (0: nearest frontier)

    # ------------------------------------------------------------------ sensing
    def observe(self, frame, collided: bool = False) -> None:
        self.xy, self.yaw = pose_xy_yaw(frame.T_world_cam)
        self.trajectory.append(self.xy.copy())
        self.occ.update(frame.depth, frame.camera, frame.T_world_cam)
        if collided and self.last_action == "move_forward":
            self.collisions_in_row += 1
            self._mark_bump()
            if self.collisions_in_row >= self.config.escape_after and not self.queue:
                self._queue_escape("turn_left" if (self.steps // 7) % 2 == 0 else "turn_right", "escape")
                self.collisions_in_row = 0
        elif self.last_action == "move_forward":
            self.collisions_in_row = 0
        self.grid = None  # replan on the new map

    def _queue_escape(self, side: str, event: str) -> None:
        """The escape manoeuvre: turn 90 degrees to ``side``, then two steps forward (logged as ``event``)."""
        n = int(round((math.pi / 2) / self.protocol.turn_angle))
        self.queue.extend([side] * n + ["move_forward"] * 2)
        self.events.append({"step": self.steps, "event": event})

    @property
    def _full_turn(self) -> int:
        """Turns in place that make one full turn."""
        return int(round(2 * math.pi / self.protocol.turn_angle))

    def _mark_bump(self) -> None:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        ahead = self.protocol.agent_radius_m + 0.1
        side = np.array([-s, c])
        pts = [self.xy + ahead * np.array([c, s]) + o * side for o in (-0.1, -0.05, 0.0, 0.05, 0.1)]
        self.occ.mark(self.occ.world_to_cell(np.array(pts)), layer="bumped")

    # ------------------------------------------------------------------ targets
    def give_up(self, xy: np.ndarray, why: str) -> None:
        ij = self.occ.world_to_cell(np.asarray(xy)[None])[0]
        r = int(np.ceil(self.config.give_up_m / self.occ.cell))
        i0, j0 = max(0, ij[0] - r), max(0, ij[1] - r)
        ii, jj = np.mgrid[i0:min(self.occ.n, ij[0] + r + 1), j0:min(self.occ.n, ij[1] + r + 1)]
        m = (ii - ij[0]) ** 2 + (jj - ij[1]) ** 2 <= r * r
        self.blocked[ii[m], jj[m]] = True
        if self.target_kind != "frontier":
            self.blocked_goals[ii[m], jj[m]] = True
        self.events.append({"step": self.steps, "event": f"give_up_{self.target_kind or 'target'}", "why": why,
                            "xy": [float(v) for v in xy]})
        self.target = None

    def is_blocked(self, xy: np.ndarray, goals_only: bool = False) -> bool:
        """Whether ``xy`` lies where a target was given up; ``goals_only``: a goal estimate or a coarse target,
        not a frontier (an explored frontier says nothing against a goal found next to it)."""
        ij = self.occ.world_to_cell(np.asarray(xy)[None])[0]
        mask = self.blocked_goals if goals_only else self.blocked
        return bool(self.occ.inside(ij) and mask[ij[0], ij[1]])

    def planning_grid(self, extra_xy: Optional[np.ndarray] = None):
        if self.grid is None or extra_xy is not None:
            pts = [self.xy] + ([] if extra_xy is None else list(np.asarray(extra_xy).reshape(-1, 2)))
            self.grid = plan_grid(self.occ, self.config.planner, include_xy=np.array(pts))
        return self.grid

    def path_length_m(self, xy: np.ndarray) -> float:
        """The planner's geodesic distance (metres) from the agent to ``xy`` on the current map; inf when it
        cannot be reached."""
        grid = self.planning_grid(extra_xy=np.asarray(xy, dtype=np.float64)[:2])
        goal, start = snap_to_open(grid, np.asarray(xy, dtype=np.float64)[:2], 0.6), snap_to_open(grid, self.xy, 0.4)
        if goal is None or start is None:
            return math.inf
        try:
            return float(FMMPlanner(grid, self.config.planner).distance_field(goal).at(start))
        except ValueError:  # scikit-fmm: no zero level set (the target is off the open grid)
            return math.inf

    def nearest_frontier(self) -> Optional[np.ndarray]:
        """World XY of the frontier cell nearest to the agent along the FMM distance (S_f; None: no reachable one).
        With a ``frontier_prior`` and a weight w > 0 the cell minimising path + w x its distance to the nearest
        prior point wins instead."""
        fr = find_frontiers(self.occ.explored, self.occ.occupied, self.config.frontier_min_cells, self.blocked)
        self.frontiers_left = bool(fr)
        if not fr:
            return None
        grid = self.planning_grid()
        start = snap_to_open(grid, self.xy, 0.3)
        if start is None:
            return None
        from_agent = grid.geodesic(start)
        prior, w = self.frontier_prior, self.frontier_prior_weight
        best, best_d = None, math.inf
        for f in fr:
            xy = self.occ.cell_to_world(f.cells.astype(np.float64))
            d = from_agent.at(xy)
            if w > 0 and prior is not None and len(prior):
                d = d + w * np.min(np.linalg.norm(xy[:, None, :] - prior[None, :, :], axis=2), axis=1)
            k = int(np.argmin(d))
            if d[k] < best_d:
                best, best_d = xy[k], float(d[k])
        return best if np.isfinite(best_d) else None

    def nearest_of(self, xy: np.ndarray) -> Optional[int]:
        """Index of the point of ``xy`` (``(K, 2)`` world) nearest to the agent along the FMM distance on the
        current map; None when none can be reached."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if not len(xy):
            return None
        grid = self.planning_grid(extra_xy=xy)
        start = snap_to_open(grid, self.xy, 0.3)
        if start is None:
            return None
        field_ = grid.geodesic(start)
        snapped = [snap_to_open(grid, p, 0.6) for p in xy]  # as step_towards reaches them
        d = np.array([math.inf if p is None else float(field_.at(p)) for p in snapped])
        k = int(np.argmin(d))
        return k if np.isfinite(d[k]) else None

    # ------------------------------------------------------------------ acting
    def set_target(self, xy: np.ndarray, kind: str) -> None:
        xy = np.asarray(xy, dtype=np.float64)[:2]
        if self.target is None or np.linalg.norm(xy - self.target) > 0.3 or kind != self.target_kind:
            self._best_d, self._best_step = math.inf, self.steps
        self.target, self.target_kind = xy, kind

    def step_towards(self, xy: np.ndarray, kind: str, arrive_m: Optional[float] = None) -> str:
        """One action towards ``xy``: a motion action, or "arrived" (within ``arrive_m`` along the planner's
        path; None: the planner's ``arrive_m``) / "unreachable" / "stuck" (the target is then given up, except
        after "arrived")."""
        if self.queue:
            return self.emit(self.queue.popleft())
        self.set_target(xy, kind)
        grid = self.planning_grid(extra_xy=self.target)
        goal = snap_to_open(grid, self.target, 0.6)
        if goal is None:
            self.give_up(self.target, "blocked")
            return "unreachable"
        planner = FMMPlanner(grid, self.config.planner)
        action, info = planner.next_action(self.xy, self.yaw, goal, self.protocol.turn_angle, arrive_m=arrive_m)
        if action == "arrived":
            return action
        if action == "unreachable":
            self.give_up(self.target, "unreachable")
            return action
        d = info["distance_m"]
        if d < self._best_d - self.config.no_progress_m:
            self._best_d, self._best_step = d, self.steps
        elif self.steps - self._best_step > self.config.no_progress_steps:
            self.give_up(self.target, "no_progress")
            return "stuck"
        return self.emit(action)

    def explore(self) -> str:
        """One action of frontier exploration (nearest frontier; turn in place when none is left, counted in
        ``no_frontier_steps`` when no frontier is left at all: the map is then explored)."""
        if self.queue:
            return self.emit(self.queue.popleft())
        for _ in range(4):
            if self.target is None or self.target_kind != "frontier" or self.is_blocked(self.target):
                self.target = self.nearest_frontier()
                self.target_kind = "frontier"
                self._best_d, self._best_step = math.inf, self.steps
            if self.target is None:
                break
            a = self.step_towards(self.target, "frontier")
            if a in ("move_forward", "turn_left", "turn_right"):
                self.no_frontier_steps = self.unreachable_steps = 0
                return a
            if a == "arrived":
                self.give_up(self.target, "explored")
        # only a map with no frontier left counts: one whose frontiers are there but unreachable from here (the
        # agent pressed into an obstacle's margin, a door not yet seen open) is not explored - until a few escapes
        # from here have not made any of them reachable
        full_turn = self._full_turn
        if not self.frontiers_left:
            self.no_frontier_steps += 1
            self.unreachable_steps = 0
        elif self.unreachable_escapes_done >= self.config.unreachable_escapes:
            self.unreachable_steps += 1
            if self.unreachable_steps >= full_turn:  # explored as far as this agent can reach
                if self.no_frontier_steps < full_turn:
                    self.events.append({"step": self.steps, "event": "frontiers_unreachable"})
                self.no_frontier_steps = full_turn
        else:
            self.no_frontier_steps = 0
            self.unreachable_steps += 1
            if self.unreachable_steps >= full_turn:
                self.unreachable_steps = 0
                self.unreachable_escapes_done += 1
                self._queue_escape("turn_left" if self.unreachable_escapes_done % 2 else "turn_right",
                                   "escape_unreachable")
                return self.emit(self.queue.popleft())
        return self.emit("turn_left")

    @property
    def exhausted(self) -> bool:
        """No frontier left (every one explored or given up) for a full turn in place: nothing is left to explore."""
        return self.no_frontier_steps >= self._full_turn

    def emit(self, action: str) -> str:
        """Record ``action`` as taken (every action an agent returns goes through here)."""
        self.last_action = action
        self.steps += 1
        return action

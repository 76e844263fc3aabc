"""The IGL-Nav agent and its baselines, behind the simulator's :class:`~iglnav_geo.navigate.agents.Agent`
interface; no privileged input (the goal photo and its intrinsics, the agent's own posed RGB-D frames).

The agents are composed from the same parts: the :class:`~iglnav_geo.navigate.navigator.Navigator` (occupancy,
frontiers, FMM actions), the agent's own odometry when frames carry no pose, the Gaussian map with its
:class:`~iglnav_geo.navigate.search.CoarseSearch`, and the :class:`~iglnav_geo.navigate.goal.GoalEstimator`.

``explore`` (:class:`ExploreAgent`): the navigator alone, frontier exploration (the floor every other agent
stands on). ``frontier`` (:class:`FrontierAgent`): + the map and the coarse search; it drives to the best S_a
location and stops there (the paper's "without stopper" row). ``igl`` (:class:`IglAgent`, paper Sec. 3.4), + the
goal estimator, per step:
  1. the frame goes into the Gaussian map (every ``map_every`` steps) and into the BEV occupancy (every step);
  2. every ``coarse_every`` steps (and right after the initial look-around) the coarse search runs on the map's
     embedding; a location whose S_a stands ``sigma_a`` above the observed cells' mean is the target. A goal
     photo without depth (``coarse_view``): the view search on the map's Gaussians instead, once the map has
     grown by ``view_growth``; its best ``view_visits`` candidates scoring ``view_min_score`` are visited in
     turn, best first, each within a visit budget (``visit_budget``) and looked at from its pose
     (``view_look_steps``), then given up for the next. A goal photo with depth (``depth_visits``): the depth
     search's best ``view_visits`` candidates, by its own rank, are visited so instead of the sigma_a rule;
  3. the raw observation is matched with the goal photo (PnP on its own depth, every ``obs_pnp_every`` steps): a
     strong PnP is a goal fix, a tentative one is confirmed when the stopper fires at its own pose, a weak one
     (``obs_hypothesis_inliers``) is a pose to render at (the stopper there, the fine stage if it fires);
  4. near an S_a target (and every ``stopper_every`` steps) the stopper renders the map at the agent pose; when
     it fires the fine stage localizes the goal; every fix passes the fix check (``fix_min_ncc``);
  5. the phase machine (:meth:`ExploreAgent.decide`) turns the state into the action.
``match-only`` (:class:`MatchOnlyAgent`, SLING-like) keeps the exploration and the observation PnP, never renders.

The phases (:class:`Phase`) and their transitions, all chosen in :meth:`ExploreAgent.decide`, in priority order:
STOP (``give_up_after``; explored with no answer) > APPROACH_GOAL / VERIFY (a goal fix: drive to it; a tentative
one is looked at from its spot, ``confirm_steps``) > APPROACH_CANDIDATE / LOOK_AROUND (an S_a target: drive to
it, turn to its viewing yaw and look around while the stopper checks) > ENDGAME (out of time: the best answer
left, a tentative fix not confirmed, else the best coarse candidate, then STOP) > EXPLORE (the next frontier).
A phase whose target cannot be reached (or is given up) drops it and the next one in the order decides.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import Enum
from typing import Optional

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.navigate.actions import MOTIONS, action_motion, wrap_angle
from iglnav_geo.navigate.goal import (  # noqa: F401  (observation_matcher, pnp_from_observation: public here too)
    GoalEstimator,
    goal_image,
    observation_matcher,
    pnp_from_observation,
)
from iglnav_geo.navigate.navigator import Navigator, NavigatorConfig, pose_xy_yaw
from iglnav_geo.navigate.search import CoarseSearch
from iglnav_geo.navigate.targets import GoalFix, Target


@dataclass
class IglConfig(ConfigBase):
    """The options of igl, frontier and explore (those that do not use a stage ignore its fields). Why each
    default is what it is: docs/tuning.md."""

    navigator: NavigatorConfig = field(default_factory=NavigatorConfig)  # occupancy, planner, recovery
    map_every: int = 2              # integrate every this many-th frame into the Gaussian map (steps)
    coarse_every: int = 20          # run the coarse search every this many steps (and right after the look-around)
    stopper_every: Optional[int] = None  # the stopper at the agent's own pose every this many steps (0: never;
    #                                 None: never while obs_pnp is on, else 4)
    near_m: float = 2.0             # within this distance of an S_a target (m) the stopper runs every step
    verify_candidates: int = 0      # after each coarse search, the stopper at this many best candidates' own
    #                                 poses; one that fires goes to the fine stage (0: off)
    stopper_tau: int = 22           # stopper threshold: inliers of the render-vs-goal-photo match (count)
    sigma_a: float = 2.5            # an S_a location survives at this z-score over the valid cells (std devs)
    visit_candidates: int = 0       # with none surviving sigma_a, visit this many best candidates in turn,
    #                                 nearest first, each looked around at (confirm_steps) (0: off)
    coarse_view: bool = True        # a goal photo without depth: igl's coarse search is the view search on the
    #                                 map's Gaussians (CoarseLocalizer.search(..., gaussians=)); False: the frustum
    view_growth: float = 0.25       # ... run (at the coarse_every rate) once the map holds this fraction more
    #                                 Gaussians than at the last view search (each new map costs a lattice build)
    view_visits: int = 3            # the best this many view candidates are visited in turn, best first
    view_min_score: Optional[float] = 0.68  # ... those scoring at least this (the view search's NCC; None: all)
    view_look_steps: int = 4        # at a view candidate: face its yaw, then look a little aside this many steps
    view_prior_gate: bool = True    # only view candidates scoring view_min_score lean exploration (False: the
    #                                 best frontier_prior_top whatever their score)
    depth_visits: bool = False      # a goal photo with depth: igl visits the depth search's best view_visits
    #                                 candidates in turn, best first by its own rank, as view candidates (visit
    #                                 budget, look, give-up; the sigma_a rule off); False: the sigma_a survivor
    visit_budget: float = 1.5       # a visited candidate not reached within this x its path length in forward
    visit_budget_steps: int = 20    # steps + this many is given up (and the next one taken)
    confirm_survivors: bool = False  # a tentative fix that survives its look-around (the fix check, run again
    #                                 there, scores at least goal_stop_min_ncc) is confirmed: STOP there (else, and
    #                                 False: given up, the endgame's answer)
    recheck_weak: bool = True       # a confirmed fix under goal_stop_min_ncc is checked again at its spot before
    #                                 STOP; refused there: given up
    frontier_prior_weight: float = 1.0  # a frontier's cost: its path length plus this x its distance to the
    frontier_prior_top: int = 5     # nearest of this many best candidates of the last search (m per m; 0: off)
    endgame_steps: int = 60         # the endgame (the best answer, then STOP) starts at least this many steps
    #                                 before the limit, earlier when its target is further (see _endgame_window)
    goal_stop_fraction: float = 0.8  # STOP within this fraction of the protocol's success distance of a
    #                                  confirmed fix where success is euclidean_xy (ground-plane straight line)
    goal_stop_fraction_geodesic: float = 0.5  # the same where success is geodesic: along the planner's path on
    #                                  the agent's own map, and no further in a straight line (never under the
    #                                  planner's arrive_m)
    goal_stop_min_ncc: Optional[float] = 0.6  # ... only for a fix the fix check scored at least this NCC
    #                                  (a weaker one is walked on to the planner's arrive_m; None: no gate)
    confirm_steps: int = 12         # steps to look around at an S_a target / a tentative fix before giving it up
    give_up_after: Optional[int] = None  # STOP after this many steps (smoke runs); None: the protocol's limit
    stop_when_explored: bool = True  # no frontier left for a full turn and no target: the endgame starts now
    coarse_weights: Optional[str] = "default"  # coarse network weights (name or file; None: untrained)
    map_weights: Optional[str] = None  # Gaussian predictor weights of the map (name or file; None: the default)
    map_stride: int = 2             # one Gaussian per map_stride^2 pixels of the agent's frames (pixels)
    obs_pnp: bool = True            # match each raw observation with the goal photo, PnP on its own depth
    obs_pnp_every: int = 1          # ... every this many steps
    obs_matcher: str = "sift"       # the observation-vs-goal matcher: orb | sift
    obs_match_scale: float = 1.5    # ... at this x the observation's angular resolution
    obs_min_inliers: int = 20       # an observation PnP with at least this many inliers is a goal fix (count)
    obs_hypothesis_inliers: int = 12  # a weaker PnP with at least this many is a pose to render at: the stopper
    #                                   there, the fine stage if it fires (count; 0: off)
    hypothesis_spacing_m: float = 0.5  # a pose this close (m) to one already rendered at is not rendered again
    fine_fallback_inliers: int = 12  # fine not localized: accept its one-shot PnP against the render (the
    #                                  'baseline') with at least this many inliers as a tentative fix (0: never)
    obs_confirm_inliers: int = 30    # an observation fix with fewer PnP inliers is tentative: at its XY the agent
    #                                  turns to the goal's yaw and looks (confirm_steps) before it stops (count)
    max_roll_deg: Optional[float] = 20.0  # reject a goal camera estimate rolled more than this (degrees; None: no
    #                                       check)
    odometry: str = "combined"       # frames without a pose (agent_pose "none"): the odometry method the agent
    #                                  tracks itself with (iglnav_geo.odometry.Tracker; the action as motion prior)
    fix_min_ncc: Optional[float] = 0.35  # keep a goal fix only when the map rendered at it agrees with the whole
    #                                  goal photo: grey-level NCC >= this over the covered pixels (None: no check)
    fix_check_width: int = 80        # width of the fix check's render (pixels)
    disagree_memory_steps: Optional[int] = 20  # a fix within 0.5 m of one the check refused is refused unchecked
    #                                  for this many steps, then checked again (None: for the rest of the episode)
    fix_min_coverage: float = 0.25  # the map covers less than this fraction of the render: no judgement (kept)
    refine_max_shift_m: float = 0.3  # refine_goal keeps a fine result this close (m) to the estimate it started from
    goal_height_range_m: Optional[tuple] = (0.0, 2.6)  # a goal camera estimate must be this far above the floor
    #                                 (m, the floor = the agent's camera height below its camera; None: no check)

    def validate(self) -> "IglConfig":
        from iglnav_geo.errors import ConfigError

        for name in ("goal_stop_fraction", "goal_stop_fraction_geodesic"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ConfigError(f"{name} is {getattr(self, name)!r}", name,
                                  "a fraction of the success distance in [0, 1)")
        return self


class Phase(str, Enum):
    """What the agent is doing this step (the report's ``phases`` lists each change with its step)."""

    EXPLORE = "explore"                        # to the next frontier
    APPROACH_CANDIDATE = "approach_candidate"  # to an S_a target
    LOOK_AROUND = "look_around"                # at an S_a target: turn to its yaw, look while the stopper checks
    VERIFY = "verify"                          # at a tentative goal fix: face its yaw, look before stopping
    APPROACH_GOAL = "approach_goal"            # to a goal fix
    ENDGAME = "endgame"                        # out of time: to the best answer left, then STOP
    STOP = "stop"


TIMING_KEYS = ("map", "coarse", "stopper", "plan", "fine", "obs_pnp", "track", "agree", "step")


def _config(config: Optional[IglConfig], options: dict) -> IglConfig:
    if config is None:  # options: IglConfig fields, nested configs as dicts (as a --config file gives them)
        from iglnav_geo.config import config_from_dict

        config = config_from_dict(IglConfig, options, "agent options")
    from iglnav_geo.config import validate_config

    return validate_config(config, "agent options")


def _copy_nav(cfg: NavigatorConfig) -> NavigatorConfig:
    import copy

    return copy.deepcopy(cfg)


class ExploreAgent:
    """``explore``: frontier exploration alone (no map, no goal photo used), and the phase machine and odometry
    every IGL agent shares (:meth:`decide`; a subclass adds the phases its parts can reach)."""

    privileged = False
    needs_frames = True

    def __init__(self, protocol, seed: int = 0, config: Optional[IglConfig] = None, **options):
        self.protocol = protocol
        self.config = _config(config, options)
        self.seed = seed
        self._coarse = None

    # ------------------------------------------------------------------ episode
    def reset(self, goal) -> None:
        self.goal = goal_image(goal)
        self.navigator = Navigator(self.protocol, _copy_nav(self.config.navigator))
        self.navigator.frontier_prior_weight = self.config.frontier_prior_weight  # the prior comes from searches
        self.map = None
        self.search: Optional[CoarseSearch] = None
        self.estimator: Optional[GoalEstimator] = None
        self.steps = 0
        self.phase, self.phase_log = Phase.EXPLORE, []
        self.fix: Optional[GoalFix] = None        # the goal fix being driven to
        self.last_fix: Optional[GoalFix] = None   # the latest goal fix, kept once dropped (the report's)
        self.target: Optional[Target] = None      # the S_a location being visited
        self.look_since: Optional[int] = None     # step of arrival at the target (looking around since)
        self.verify_since: Optional[int] = None   # step of arrival at a tentative fix (looking since)
        self.fallback_xy: Optional[np.ndarray] = None  # a tentative fix not confirmed at its spot (endgame answer)
        self.rejected: list = []
        self.in_endgame = False                   # once begun, the endgame goes on
        self.target_budget: Optional[tuple] = None  # (step set, steps allowed) of a visited target
        self.view_searches: list = []             # (step, Gaussians) of each view search
        self._endgame_est = None                  # (step, target XY, steps needed) of the last estimate
        self.timing = {k: [] for k in TIMING_KEYS}
        self._tracker, self._last_action, self.track_status = None, None, {}

    # ------------------------------------------------------------------ state seen from outside
    @property
    def goal_T(self) -> Optional[np.ndarray]:
        return None if self.last_fix is None else self.last_fix.T_world_cam

    @property
    def goal_xy(self) -> Optional[np.ndarray]:
        return None if self.fix is None else self.fix.xy

    @property
    def goal_source(self) -> Optional[str]:
        return None if self.fix is None else self.fix.source

    @property
    def goal_confirmed(self) -> bool:
        return self.last_fix is not None and self.last_fix.confirmed

    @property
    def goal_ncc(self) -> Optional[float]:
        return None if self.last_fix is None else self.last_fix.ncc

    @property
    def best_guess(self) -> Optional[np.ndarray]:
        """XY of the best coarse candidate of the last search, surviving or not (the endgame's target)."""
        return None if self.search is None else self.search.best_guess

    @best_guess.setter
    def best_guess(self, xy) -> None:
        self.search.best_guess = xy

    @property
    def last_bev_score(self):
        return None if self.search is None else self.search.last_bev_score

    @property
    def last_coarse(self):
        return None if self.search is None else self.search.last

    def _set_fix(self, fix: GoalFix) -> None:
        self.fix = self.last_fix = fix
        self.verify_since = None

    # ------------------------------------------------------------------ acting
    def _track(self, frame):
        """A frame without a pose gets the odometry's: the world is the first frame's camera put upright at the
        protocol's camera height (the mounting is known; heading 0 along +x), the last action the motion prior."""
        from dataclasses import replace as dc_replace

        if self._tracker is None:
            from iglnav_geo.odometry import Tracker

            self._tracker = Tracker(self.config.odometry)
            self._T0 = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0],
                                 [0.0, 0.0, 0.0, 1.0]])
            self._T0[2, 3] = self.protocol.camera_height_m
        prior = None if self._last_action is None else action_motion(self._last_action, self.protocol.forward_step_m,
                                                                     self.protocol.turn_angle)
        t = time.perf_counter()
        T, h = self._tracker.track(frame, prior)
        self.timing["track"].append(time.perf_counter() - t)
        self.track_status[h.status] = self.track_status.get(h.status, 0) + 1
        return dc_replace(frame, T_world_cam=self._T0 @ np.asarray(T, dtype=np.float64))

    def act(self, obs) -> str:
        a = self._act(obs)
        self._last_action = a
        return a

    def _act(self, obs) -> str:
        t0 = time.perf_counter()
        frame = obs.frame
        if frame.T_world_cam is None:
            frame = self._track(frame)
        self.navigator.observe(frame, obs.collided)
        fine_t = sum(self.timing["fine"])
        self._sense(frame, float(frame.T_world_cam[2, 3]) - self.protocol.camera_height_m)
        t = time.perf_counter()
        action = self._decide(self.navigator)
        self.timing["plan"].append(time.perf_counter() - t)
        self.steps += 1
        self.timing["step"].append(time.perf_counter() - t0 - (sum(self.timing["fine"]) - fine_t))
        return action

    def _sense(self, frame, floor_z: float) -> None:
        """What the agent's parts make of the frame before it decides (explore: the occupancy only)."""

    # ------------------------------------------------------------------ the phase machine
    def _decide(self, nav) -> str:
        phase, action = self.decide(nav)
        if phase is not self.phase or not self.phase_log:
            self.phase_log.append({"step": self.steps, "phase": phase.value})
        self.phase = phase
        return action

    def decide(self, nav) -> tuple[Phase, str]:
        """``(phase, action)`` of this step: every transition, in priority order (see the module docstring)."""
        c = self.config
        if c.give_up_after is not None and self.steps >= c.give_up_after:
            return Phase.STOP, "stop"
        left = self.protocol.max_steps - self.steps
        explored = c.stop_when_explored and nav.exhausted and self.fix is None and self.target is None
        if explored and self.fallback_xy is None and self.best_guess is None:
            return Phase.STOP, "stop"
        # explored: the endgame's answer (or STOP) now; else once the steps left only just reach its target
        self.in_endgame = self.in_endgame or explored or left <= self._endgame_window(nav, left)
        for phase in (self._goal_phase, self._candidate_phase, self._endgame_phase):
            out = phase(nav, self.in_endgame)
            if out is not None:
                return out
        return Phase.EXPLORE, nav.explore()

    def _goal_phase(self, nav, endgame: bool) -> Optional[tuple[Phase, str]]:
        """APPROACH_GOAL / VERIFY / STOP at a goal fix; None once there is none (or it was dropped)."""
        return None

    def _candidate_phase(self, nav, endgame: bool) -> Optional[tuple[Phase, str]]:
        """APPROACH_CANDIDATE / LOOK_AROUND / STOP at an S_a target; None once there is none (or it was dropped)."""
        tg = self.target
        if tg is None:
            return None
        a = nav.step_towards(tg.xy, "coarse")
        if a in MOTIONS:
            return Phase.APPROACH_CANDIDATE, a
        if a == "arrived":
            out = self._at_candidate(nav, tg, endgame)
            if out is not None:
                return out
        self.target, self.look_since = None, None
        return None

    def _at_candidate(self, nav, tg: Target, endgame: bool) -> Optional[tuple[Phase, str]]:
        """Arrived at an S_a target: the coarse estimate is the answer (frontier)."""
        return Phase.STOP, "stop"

    def _endgame_phase(self, nav, endgame: bool) -> Optional[tuple[Phase, str]]:
        """ENDGAME / STOP: out of time, a tentative fix is a better answer than the coarse search's best candidate;
        None when there is no answer left (or it cannot be reached: dropped)."""
        if not endgame or (self.fallback_xy is None and self.best_guess is None):
            return None
        target = self.fallback_xy if self.fallback_xy is not None else self.best_guess
        a = nav.step_towards(target, "endgame")
        if a in MOTIONS:
            return Phase.ENDGAME, a
        if a == "arrived":
            return Phase.STOP, "stop"
        if self.fallback_xy is not None:
            self.fallback_xy = None
        else:
            self.best_guess = None
        return None

    def _endgame_window(self, nav, left: int) -> int:
        """Steps before the limit at which the endgame starts: ``endgame_steps``, or more when its target (a
        tentative fix, else the best coarse candidate) is further away than that: 1.5 x its geodesic distance in
        forward steps (turns) + 10, at most 2 x ``endgame_steps``; re-estimated every 10 steps once fewer than
        that many steps are left."""
        c = self.config
        target = self.fallback_xy if self.fallback_xy is not None else self.best_guess
        cap = 2 * c.endgame_steps
        if target is None or left > cap:
            return c.endgame_steps
        est = self._endgame_est
        if est is None or self.steps - est[0] >= 10 or not np.allclose(est[1], target):
            d = nav.path_length_m(target)
            need = int(1.5 * d / self.protocol.forward_step_m) + 10 if np.isfinite(d) else 0
            self._endgame_est = est = (self.steps, np.array(target, dtype=np.float64), need)
        return max(c.endgame_steps, min(est[2], cap))

    # ------------------------------------------------------------------ results
    def report(self) -> dict:
        med = {k: (float(np.median(v)) if v else None) for k, v in self.timing.items()}
        est = self.estimator
        logs = {k: (getattr(est, k) if est is not None else []) for k in
                ("stopper_log", "fine_log", "obs_log", "agreement_log")}
        out = {"coarse_targets": (self.search.log if self.search is not None else [])[-50:],
               "stopper_decisions": logs["stopper_log"],
               "stopper_fired": any(d["fire"] for d in logs["stopper_log"]), "fine": logs["fine_log"],
               "observation_matches": logs["obs_log"][-50:], "goal_localized": self.goal_T is not None,
               "goal_source": self.goal_source, "goal_step": None if self.last_fix is None else self.last_fix.step,
               "goal_confirmed": self.goal_confirmed, "goal_ncc": self.goal_ncc,
               "goal_rejected": self.rejected[-20:], "fix_checks": logs["agreement_log"][-30:],
               "tracking": self.track_status or None,
               "median_seconds": med, "fine_seconds_total": float(sum(self.timing["fine"])),
               "recovery_events": self.navigator.events[-50:], "phases": self.phase_log[-100:]}
        if self.goal_T is not None:
            out["goal_T_world_cam"] = self.goal_T.tolist()
        return out


class FrontierAgent(ExploreAgent):
    """``frontier``: exploration plus the Gaussian map and its coarse search; it drives to the best surviving
    S_a location (else, in the endgame, to the best candidate) and stops there, with nothing to confirm it."""

    visits = False  # nothing confirms a visited candidate: visit_candidates does not apply
    view = False    # ... nor a view candidate: the frustum kernel's S_a (coarse_view does not apply)

    def reset(self, goal) -> None:
        super().reset(goal)
        from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig

        c = self.config
        self.map = GaussianMap(GaussianMapConfig(weights=c.map_weights, stride=c.map_stride, torch_threads=1))
        self.search = CoarseSearch(c, self.goal, visits=c.visit_candidates if self.visits else 0,
                                   timing=self.timing, localizer=lambda: self.coarse, ranked=self.ranked_mode)

    @property
    def coarse(self):
        """The coarse localizer (its network loaded once per agent, used by every episode's search)."""
        if self._coarse is None:
            from iglnav_geo.localize.coarse import CoarseLocalizer

            self._coarse = CoarseLocalizer(weights=self.config.coarse_weights)
        return self._coarse

    def _sense(self, frame, floor_z: float) -> None:
        if self.steps % self.config.map_every == 0:
            t = time.perf_counter()
            self.map.integrate(frame)
            self.timing["map"].append(time.perf_counter() - t)
        if self._search_due():
            self._search(floor_z)

    @property
    def view_mode(self) -> bool:
        """The coarse search is the view search: a goal photo without depth, an agent that confirms visits
        (``view``) and ``coarse_view`` on."""
        d = self.goal.depth
        return self.view and self.config.coarse_view and (d is None or not np.any(np.asarray(d) > 0))

    @property
    def ranked_mode(self) -> bool:
        """The depth search's best candidates are visited by its rank: a goal photo with depth, an agent that
        confirms visits (``view``) and ``depth_visits`` on."""
        d = self.goal.depth
        return self.view and self.config.depth_visits and d is not None and bool(np.any(np.asarray(d) > 0))

    def _search_due(self) -> bool:
        spinning = bool(self.navigator.queue) and self.steps < 2 * math.pi / self.protocol.turn_angle + 1
        if spinning or self.fix is not None or self.map is None or not len(self.map):
            return False
        if self.search.last is None:
            return True
        if self.steps % self.config.coarse_every:
            return False
        if self.view_mode and self.view_searches:  # a new lattice only once the map has grown enough
            return len(self.map) >= (1.0 + self.config.view_growth) * self.view_searches[-1][1]
        return True

    def _search(self, floor_z: float) -> None:
        looking = self.look_since is not None  # being looked around at: kept until confirmed or given up
        view = self.view_mode
        if view:
            self.view_searches.append((self.steps, len(self.map)))
        tg = self.search.run(self.map.embedding(), self.navigator, self.steps, looking,
                             gaussians=self.map.gaussians if view else None)
        if looking:
            return
        if (view or self.search.ranked) and self.target is not None and self.target.source == "view":
            if tg is not None:  # a visit under way goes on; the new best waits its turn
                self.search.visit_pool.insert(0, tg)
            return
        self.target = tg


class IglAgent(FrontierAgent):
    """``igl``: all stages; the goal estimator finds and checks goal fixes, the phases drive to them."""

    visits = True
    view = True

    def reset(self, goal) -> None:
        super().reset(goal)
        self.estimator = GoalEstimator(self.config, self.goal, self.map, seed=self.seed, timing=self.timing)

    # ------------------------------------------------------------------ sensing
    def _sense(self, frame, floor_z: float) -> None:
        super()._sense(frame, floor_z)
        # the raw observation against the goal photo: finds the goal while none is known, and re-localizes it
        # (each new fix replaces a map-derived one: a closer view with real depth is the better estimate)
        if self.config.obs_pnp and self.steps % self.config.obs_pnp_every == 0:
            self._observe_goal(frame, floor_z)
        self._stopper_at_agent(frame, floor_z)
        if self.target is None and self.search.visit_pool and self.fix is None and not self.in_endgame:
            self.target = self.search.next_visit(self.navigator, self.steps)

    def _search(self, floor_z: float) -> None:
        super()._search(floor_z)
        if self.config.verify_candidates and self.search.last is not None:
            fix = self.estimator.verify_candidates(self.search.last.candidates, floor_z, self.steps,
                                                   self.navigator.is_blocked)
            if fix is not None:
                self._set_fix(fix)

    def _observe_goal(self, frame, floor_z: float) -> None:
        c, est = self.config, self.estimator
        T, n = est.observe(frame, floor_z, self.steps)
        if T is not None and self.fix is None and self.navigator.is_blocked(T[:2, 3], goals_only=True):
            T = None  # where a fix was already rejected
        if T is None:
            return
        if n < c.obs_min_inliers:  # only a pose to render at (obs_hypothesis_inliers)
            if self.fix is None and 0 < c.obs_hypothesis_inliers <= n:
                fix = est.at_hypothesis(T, floor_z, self.steps)
                if fix is not None:
                    self._set_fix(fix)
            return
        if self.fix is not None and self.fix.source == "observation" and n <= self.fix.inliers:
            return  # not better than the observation fix held
        fix = est.checked_fix(T, "observation", self.steps, confirmed=n >= c.obs_confirm_inliers, inliers=n)
        if fix is None:
            return
        self._set_fix(fix)
        if not fix.confirmed and est.stopper(T, self.steps, at="observation"):
            fix.confirmed = True  # the map rendered at the fix's own pose agrees with the goal photo

    def _stopper_at_agent(self, frame, floor_z: float) -> None:
        c = self.config
        if self.fix is not None or self.map is None or not len(self.map):
            return
        near = self.target is not None and np.linalg.norm(self.navigator.xy - self.target.xy) < c.near_m
        every = c.stopper_every if c.stopper_every is not None else (0 if c.obs_pnp else 4)
        if (every > 0 and self.steps % every == 0) or near:
            if self.estimator.stopper(frame.T_world_cam, self.steps):
                inits = [frame.T_world_cam] + ([self.target.T_world_cam] if self.target is not None else [])
                fix = self.estimator.fine(inits, floor_z, self.steps)
                if fix is not None:
                    self._set_fix(fix)

    def refine_goal(self) -> Optional[dict]:
        """The fine stage once more from the goal estimate, on the final map (a replay's end: the map then holds
        every frame). Kept when it localizes within ``refine_max_shift_m`` of the estimate; returns its log."""
        if self.last_fix is None or self.map is None or not len(self.map):
            return None
        fix, entry = self.estimator.refine(self.last_fix, self.goal_source, self.steps)
        if fix is not None:
            self._set_fix(fix)
        return entry

    # ------------------------------------------------------------------ phases
    def _goal_phase(self, nav, endgame: bool) -> Optional[tuple[Phase, str]]:
        fix = self.fix
        if fix is None:
            return None
        c, sd = self.config, self.protocol.success_distance_m
        sure = c.goal_stop_min_ncc is None or (fix.ncc is not None and fix.ncc >= c.goal_stop_min_ncc)
        stop_m = None
        if (fix.confirmed or endgame) and sure:
            d_xy = float(np.linalg.norm(nav.xy - fix.xy))
            if self.protocol.success_metric == "euclidean_xy":
                if d_xy <= c.goal_stop_fraction * sd:
                    return Phase.STOP, "stop"
            else:  # geodesic: the planner's path, to the goal snapped to open floor, and the straight line
                stop_m = max(nav.config.planner.arrive_m, c.goal_stop_fraction_geodesic * sd)
                stop_m = stop_m if d_xy <= stop_m else None
        a = nav.step_towards(fix.xy, "goal", arrive_m=stop_m)
        if a in MOTIONS:
            return Phase.APPROACH_GOAL, a
        if a == "arrived" or np.linalg.norm(nav.xy - fix.xy) < sd * 0.8:
            if fix.confirmed or endgame:
                if endgame or sure or not c.recheck_weak or fix.rechecked or self._recheck(nav, fix):
                    return Phase.STOP, "stop"
                self.fix = None  # refused at its own spot: search on
                return None
            out = self._verify(nav, fix)
            if out is not None:
                return out
        self.fix = None  # the estimate cannot be reached or was not confirmed: search on
        return None

    def _recheck(self, nav, fix: GoalFix) -> bool:
        """The fix check once more at the fix's spot (the map now holds the agent's views from there): kept (its
        NCC updated) or given up."""
        fix.rechecked = True
        chk = self.estimator.check(fix.T_world_cam, "recheck", self.steps)
        if chk.ncc is not None:
            fix.ncc = chk.ncc
        if chk.ok:
            return True
        self.rejected.append({"step": self.steps, "xy": fix.xy.tolist(), "source": fix.source, "why": "recheck"})
        nav.give_up(fix.xy, "recheck")
        return False

    def _verify(self, nav, fix: GoalFix) -> Optional[tuple[Phase, str]]:
        """At a tentative fix: face the goal's yaw and look (observation PnP runs on) before stopping; not
        confirmed within ``confirm_steps``: kept as the endgame's answer, given up (None)."""
        gyaw = math.atan2(fix.T_world_cam[1, 2], fix.T_world_cam[0, 2])
        err = wrap_angle(gyaw - nav.yaw)
        if abs(err) > self.protocol.turn_angle / 2 and self.verify_since is None:
            return Phase.VERIFY, nav.emit("turn_left" if err > 0 else "turn_right")
        if self.verify_since is None:
            self.verify_since = self.steps
        if self.steps - self.verify_since < self.config.confirm_steps:
            k = self.steps - self.verify_since
            return Phase.VERIFY, nav.emit("turn_left" if (k // 2) % 2 == 0 else "turn_right")  # look a little aside
        if self.config.confirm_survivors:  # nothing replaced it while looking: the check once more decides
            fix.rechecked = True
            chk = self.estimator.check(fix.T_world_cam, "survivor", self.steps)
            least = self.config.goal_stop_min_ncc
            if chk.ok and (least is None or (chk.ncc is not None and chk.ncc >= least)):
                fix.confirmed = True
                fix.ncc = chk.ncc if chk.ncc is not None else fix.ncc
                return Phase.STOP, "stop"
        self.fallback_xy = fix.xy
        self.rejected.append({"step": self.steps, "xy": fix.xy.tolist(), "source": fix.source})
        nav.give_up(fix.xy, "not_confirmed")
        return None

    def _candidate_phase(self, nav, endgame: bool) -> Optional[tuple[Phase, str]]:
        """The S_a target's phases, with a visit budget: a visited target (``view`` / ``visit``) not reached
        within ``visit_budget`` x its path length (in forward steps, the straight line x 1.5 where no path is
        known yet) + ``visit_budget_steps`` is given up."""
        tg, c = self.target, self.config
        if tg is not None and tg.source in ("view", "visit") and self.look_since is None and not endgame:
            if self.target_budget is None or self.target_budget[0] is not tg:
                d = nav.path_length_m(tg.xy)
                d = d if np.isfinite(d) else 1.5 * float(np.linalg.norm(np.asarray(tg.xy) - nav.xy))
                self.target_budget = (tg, self.steps, int(c.visit_budget * d / self.protocol.forward_step_m)
                                      + c.visit_budget_steps)
            elif self.steps - self.target_budget[1] > self.target_budget[2]:
                nav.give_up(tg.xy, "visit_budget")
                self.target, self.look_since = None, None
                return None
        return super()._candidate_phase(nav, endgame)

    def _at_candidate(self, nav, tg: Target, endgame: bool) -> Optional[tuple[Phase, str]]:
        """Arrived at an S_a target: turn to its viewing yaw (the stopper compares like with like), then look
        around for ``confirm_steps`` (STOP there in the endgame); not confirmed: given up (None). A view
        candidate is the goal camera's own pose: facing its yaw, a look a little aside (``view_look_steps``)."""
        err = wrap_angle(tg.yaw - nav.yaw)
        if abs(err) > self.protocol.turn_angle / 2 and (self.look_since is None or tg.source != "view"):
            return Phase.LOOK_AROUND, nav.emit("turn_left" if err > 0 else "turn_right")
        if self.look_since is None:
            self.look_since = self.steps
        if endgame:
            return Phase.STOP, "stop"  # out of time: the coarse estimate is the best answer left
        k = self.steps - self.look_since
        if tg.source == "view" and k < self.config.view_look_steps:
            return Phase.LOOK_AROUND, nav.emit("turn_left" if (k // 2) % 2 == 0 else "turn_right")
        if tg.source != "view" and k < self.config.confirm_steps:
            return Phase.LOOK_AROUND, nav.emit("turn_left")  # look around here while the stopper checks
        nav.give_up(tg.xy, "not_confirmed")
        return None


class MatchOnlyAgent:
    """``match-only`` (SLING-like): frontier exploration; each observation is matched with the goal photo
    (igl's observation matcher, :func:`~iglnav_geo.navigate.goal.observation_matcher`) and, with at least
    ``min_inliers`` geometric inliers, the goal camera is solved by RANSAC PnP from the observation's depth (no map
    rendering); the estimate's XY becomes the destination. It matches at igl's rate (``match_every`` 1, igl's
    ``obs_pnp_every``), so the two agents differ in what igl adds, not in how often they look."""

    privileged = False
    needs_frames = True

    def __init__(self, protocol, seed: int = 0, navigator: Optional[NavigatorConfig] = None, match_every: int = 1,
                 min_inliers: int = 25, stop_when_explored: bool = True, matcher: str = "sift",
                 match_scale: float = 1.5, **_):
        self.protocol = protocol
        self.nav_config = navigator or NavigatorConfig()
        self.match_every = int(match_every)
        self.min_inliers = int(min_inliers)
        self.stop_when_explored = bool(stop_when_explored)  # nothing left to explore and no goal: STOP
        self.matcher_kind, self.match_scale = str(matcher), float(match_scale)  # igl's observation matcher
        self.seed = seed

    def reset(self, goal) -> None:
        self.goal = goal_image(goal)
        self.navigator = Navigator(self.protocol, _copy_nav(self.nav_config))
        self.matcher = observation_matcher(self.matcher_kind, self.match_scale, seed=self.seed)
        self.steps = 0
        self.goal_T = None
        self.goal_xy = None
        self.log: list = []
        self.timing = {"match": [], "step": []}

    def solve(self, frame) -> Optional[np.ndarray]:
        """Goal camera ``T_world_cam`` from one observation, or None."""
        T, entry = pnp_from_observation(self.matcher, frame, self.goal, self.min_inliers)
        entry["step"] = self.steps
        self.log.append(entry)
        return T

    def act(self, obs) -> str:
        t0 = time.perf_counter()
        nav = self.navigator
        nav.observe(obs.frame, obs.collided)
        if self.goal_xy is None and self.steps % self.match_every == 0:
            t = time.perf_counter()
            T = self.solve(obs.frame)
            self.timing["match"].append(time.perf_counter() - t)
            if T is not None:
                self.goal_T, self.goal_xy = T, T[:2, 3].copy()
        self.steps += 1
        a = None
        if self.goal_xy is not None:
            a = nav.step_towards(self.goal_xy, "goal")
            if a not in MOTIONS:
                if a == "arrived" or np.linalg.norm(nav.xy - self.goal_xy) < self.protocol.success_distance_m * 0.8:
                    a = "stop"
                else:
                    self.goal_xy, a = None, None
        if a is None:
            a = "stop" if self.stop_when_explored and nav.exhausted else nav.explore()
        self.timing["step"].append(time.perf_counter() - t0)
        return a

    def report(self) -> dict:
        out = {"matches": self.log[-100:], "goal_localized": self.goal_T is not None,
               "median_seconds": {k: (float(np.median(v)) if v else None) for k, v in self.timing.items()},
               "recovery_events": self.navigator.events[-50:]}
        if self.goal_T is not None:
            out["goal_T_world_cam"] = self.goal_T.tolist()
        return out


def make_igl(protocol, seed: int = 0, **options) -> IglAgent:
    return IglAgent(protocol, seed=seed, **options)


def make_frontier(protocol, seed: int = 0, **options) -> FrontierAgent:
    return FrontierAgent(protocol, seed=seed, **options)


def make_explore(protocol, seed: int = 0, **options) -> ExploreAgent:
    """Frontier exploration alone (no map, no goal photo used): the floor every other agent stands on."""
    return ExploreAgent(protocol, seed=seed, **options)


def make_match_only(protocol, seed: int = 0, **options) -> MatchOnlyAgent:
    return MatchOnlyAgent(protocol, seed=seed, **options)


__all__ = ["ExploreAgent", "FrontierAgent", "IglAgent", "IglConfig", "MatchOnlyAgent", "Phase", "make_explore",
           "make_frontier", "make_igl", "make_match_only", "pose_xy_yaw"]

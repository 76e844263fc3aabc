"""The IGL-Nav agent and its baselines, behind the simulator's :class:`~iglnav_geo.navigate.agents.Agent`
interface; no privileged input (the goal photo and its intrinsics, the agent's own posed RGB-D frames).

``igl`` (paper Sec. 3.4), per step:
  1. the frame goes into the Gaussian map (every ``map_every`` steps, one Gaussian per ``map_stride``^2 pixels) and
     into the BEV occupancy (every step);
  2. every ``coarse_every`` steps (and right after the initial look-around) the coarse search runs on the map's
     embedding: S_a is its BEV score; a location survives when its peak stands ``sigma_a`` standard deviations
     above the mean score of the observed cells (S_a's scale depends on the projection heads; a z-score does not);
     right after each search (``verify_candidates``, off by default since session 10) the stopper renders the map
     at the best candidates' own poses
     (goal intrinsics); one that fires starts the fine stage from that pose: a goal fix from wherever the agent is;
  3. target: the best surviving S_a location (not given up), else (``visit_candidates``, off) the best
     candidates of the last search, nearest first, else the nearest frontier (S_f); Fast Marching gives the action. At an S_a target the agent turns to the candidate's viewing yaw so that the stopper can
     compare like with like; an S_a target that the stopper does not confirm within ``confirm_steps`` is given up;
  4. every ``stopper_every`` steps (off by default while the camera image is matched, see below; every step
     within ``near_m`` of an S_a target) the stopper renders the map
     at the agent pose with the goal camera and matches it with the goal photo; when it fires, the fine stage
     localizes the goal (6-DoF, from the agent pose, then from the best coarse candidate); a localized goal's XY
     becomes the destination: FMM to it, then STOP (both protocols: STOP ends the episode at the goal);
     the raw observation is matched with the goal photo too (PnP on its own depth, every ``obs_pnp_every``
     steps): a strong PnP is a goal fix, a tentative one is confirmed when the stopper fires at its own pose, a
     weak one (``obs_hypothesis_inliers``) is only a pose to render at: the stopper there, the fine stage if it
     fires (renders at the goal camera's own height and pitch, where the agent never stood);
  5. with ``endgame_steps`` steps left and no localized goal the agent goes to the best coarse candidate of the
     last search (surviving sigma_a or not) and stops there: without STOP the final position is the answer.
Rates: the map every 2nd step (a 15-degree turn changes an eighth of a 120-degree view; integrating costs as
much as the rest of the step), the coarse search every 20 steps and right after the look-around (it costs the
most, 1-2 s on a loaded 2-core machine, and S_a changes only as the map grows), the camera image against the
goal photo every step, the stopper only where it can see what the agent cannot: at weak PnP poses (the goal
camera's own height and pitch) and near an S_a target (session 10: at the agent's own pose every 4 steps and at
the best 5 coarse candidates after each search it fired 6 times in 1405 and once in 1217 renders on the tuning
files, all in one episode that fails either way, and no success came from those renders held out; see the README).

``frontier`` is ``igl`` without stopper and fine stage: it drives to the best S_a location and stops there
(the paper's "without stopper" row). ``match-only`` (SLING-like) keeps the exploration but never renders from the
map: it matches each raw observation with the goal photo (igl's observation matcher: SIFT at one angular
resolution) and, with enough inliers, solves the goal camera by PnP from the observation's own depth, then
drives there.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Optional

import numpy as np

from iglnav_geo.navigate.navigator import Navigator, NavigatorConfig, pose_xy_yaw

MOTIONS = ("move_forward", "turn_left", "turn_right")


@dataclass
class IglConfig:
    navigator: NavigatorConfig = field(default_factory=NavigatorConfig)
    use_coarse: bool = True
    use_stopper: bool = True
    use_fine: bool = True
    map_every: int = 2
    coarse_every: int = 20
    stopper_every: Optional[int] = None  # the stopper at the agent's own pose every this many steps (0: never;
    #                                 None: never while obs_pnp is on, else 4). The camera image at that pose,
    #                                 matched with the goal photo, has real pixels and depth; the map rendered
    #                                 there has neither's detail. Session 10, at 4 on the session-9 code: 6 firings
    #                                 in 1405 renders on the tuning files (apartments 7 / 101, 18 episodes), all in
    #                                 one episode that fails with or without them; 2 in 4743 on the 84 held-out
    #                                 episodes, no success from either; a render (~140 ms) every 4th step
    near_m: float = 2.0
    verify_candidates: int = 0      # after each coarse search the stopper renders the map at this many best
    #                                 candidates' poses; one that fires goes to the fine stage (0: off). Off since
    #                                 session 10: the agent's goal photo has no depth, its coarse candidates are
    #                                 rarely near the goal (see visit_candidates): at 5, 1 firing in 1217 renders
    #                                 on the tuning files (the episode above), 19 in 4116 held out, no success
    #                                 from any, for 5 renders after every search
    stopper_tau: int = 22           # calibrated on the agent's map (stride 2): pipelines/calibrate_stopper.py on
    #                                 builtin:apartment-7 (tuning), 8 narrow + 8 wide episodes seed 7, 448 agent poses
    #                                 (89 with the goal within 2 m and >= 30% view overlap): views with < 10% overlap
    #                                 reach 15 inliers (median), 22 at most; tau 22: precision 0.78 (0.93 counting
    #                                 overlapping views beyond 2 m), recall 0.24; tau 20: 0.65 / 0.27. Every firing
    #                                 is checked by the fine stage, so a false fire costs one fine call
    sigma_a: float = 2.5            # z-score of a candidate's S_a over the valid cells
    visit_candidates: int = 0       # with no candidate surviving sigma_a, the best this many candidates of the
    #                                 last search are S_a targets too, visited nearest first (path length), each
    #                                 looked around at (confirm_steps) and given up when not confirmed; 0: off.
    #                                 The agent's goal photo has no depth, so its search has no verification stage
    #                                 and its z-scores stay 1-2 (tuning apartment-7 wide, seed 77): none survives
    #                                 2.5, yet a candidate within 1 m of the goal ranks 0-4 in 13 of 25 searches;
    #                                 there visiting 5 took episodes 1 / 3 from SPL 0.42 / 0.06 to 0.95 / 0.78.
    #                                 Off: held out (apartment-13, narrow episodes 0-5 + wide 0-3) 4 of 10 against
    #                                 7 of 10 without; each new search brings new wrong candidates, and 6-8 visits
    #                                 of ~40 steps used up episodes that exploration solves (match-only too)
    frontier_prior_weight: float = 1.0  # exploration leans towards the last coarse search's best
    frontier_prior_top: int = 5     # frontier_prior_top candidates: a frontier cell's cost is its path length
    #                                 plus this weight x its distance to the nearest of them (0: the paper's
    #                                 nearest frontier). S_a without goal depth rarely clears sigma_a, yet a
    #                                 candidate within 1 m of the goal ranks 0-4 in half the searches (see
    #                                 visit_candidates); leaning on them costs no visit and gives nothing up. Session
    #                                 11, tuning apartments 7 / 101 narrow + wide (24 episodes): 14 -> 18
    #                                 successes, SPL 0.449 -> 0.585 (one lost: 101 wide 5)
    endgame_steps: int = 60         # the endgame (the best answer, then STOP) starts at least this many steps before
    #                                 the limit, earlier when its target is further (see _endgame_window)
    goal_stop_fraction: float = 0.8  # a confirmed goal fix counts as reached (STOP) within this fraction of the
    #                                  protocol's success distance of it, measured as the protocol measures
    #                                  success: in the ground plane (euclidean_xy, straight line: 0.8 m at 1 m,
    #                                  also across a table or a wall's end), along the planner's path (geodesic:
    #                                  see goal_stop_fraction_geodesic). Session 12 stopped 0.5 m along the path
    #                                  for both. Tuning apartments 7 / 101 (session 11): every accepted fix within
    #                                  1 m of the goal was 1.2 cm off (median), 6.8 cm at most, so 0.8 m keeps a
    #                                  0.13 m margin beyond the worst; session-13 tuning, apartment-7 narrow
    #                                  episodes 0-3 at 0.8 m along the path: the same successes, 1 step shorter
    #                                  each. Held out (97): SPL 0.556, no failure from it. Only igl: match-only
    #                                  keeps the planner's 0.3 m
    goal_stop_fraction_geodesic: float = 0.5  # the same where success is geodesic (Habitat ImageNav): within
    #                                  this fraction along the planner's path on the agent's own (inflated) map,
    #                                  and no further in a straight line; never under the planner's arrive_m,
    #                                  0.3 m, the radius before session 12
    goal_stop_min_ncc: Optional[float] = 0.6  # ... and only when the fix check scored the fix at least this
    #                                  (the map's render at it against the goal photo); a weaker fix is walked on
    #                                  to 0.3 m, where the camera image may still correct it. Tuning (session 11
    #                                  runs): all 5 accepted fixes > 1.5 m off scored 0.03-0.56, 55 of 57 within
    #                                  1 m >= 0.59. Held out (session 12, gate off) a 1.2 m-off fix at 0.43 was
    #                                  stopped at before the right one came, 4 steps later. None: no gate
    confirm_steps: int = 12         # at an S_a target: steps to wait for the stopper before giving it up
    give_up_after: Optional[int] = None  # STOP after this many steps (smoke runs); None: the protocol's limit
    stop_when_explored: bool = True  # no frontier left for a full turn and no target left: the endgame starts
    #                                  now (go to the best answer and STOP) instead of turning in place to the step
    #                                  limit; the failing episodes then end early (a cost, never a success, saved)
    coarse_weights: Optional[str] = "default"
    map_weights: Optional[str] = None
    map_stride: int = 2             # one Gaussian per map_stride^2 pixels of the agent's 320x240 HFOV-120 frames.
    #                                 The map's default (4, chosen for 640x480 at fx 525) leaves the renders of this
    #                                 wide camera unmatchable: at the TRUE goal pose (builtin:apartment-7, tuning,
    #                                 map ending 1 m before the goal) ORB inliers 16 -> 60 (median of 6 wide goals),
    #                                 the inliers' offset from the true pixel 62 -> 2.5 px, PnP on the lifted points
    #                                 within 10 cm for 1 -> 4 of 6; stride 3: 18 inliers, 3 of 6. Cost: ~3x per frame
    obs_pnp: bool = True            # also match each raw observation with the goal photo and solve PnP on its own
    #                                 depth (every obs_pnp_every steps): the fallback when the map render does not
    #                                 match, and the re-localization on the way to a map-derived goal
    obs_pnp_every: int = 1          # every step since session 10 (was 2; the renders dropped above paid for it).
    #                                 Tuning apartments 7 / 101 (24 episodes): 13 against 11 successes, SPL 0.43
    #                                 against 0.36, no episode lost: a goal in view at an odd step of a turn
    #                                 (tuning apartment-101 narrow episode 3: SPL 1.0 in 37 steps, was a failure)
    obs_matcher: str = "sift"       # the observation-vs-goal matcher (orb | sift), at obs_match_scale x the
    obs_match_scale: float = 1.5    # observation's angular resolution (see observation_matcher: the bench)
    obs_min_inliers: int = 20
    obs_hypothesis_inliers: int = 12  # a weaker observation PnP (this many inliers up to obs_min_inliers) is no fix,
    #                                   only a pose to render at: the stopper there, the fine stage if it fires
    #                                   (0: off). Renders are where the goal camera's own height and pitch count:
    #                                   at the true goal pose of tuning apartment-7 (6 wide goals, oracle-walk map)
    #                                   the stopper saw 104/63/16/28/156/56 inliers, at the agent's height and
    #                                   pitch on the same spot 22/23/14/13/150/21 (tau 22)
    hypothesis_spacing_m: float = 0.5  # a pose this close to one already rendered at is not rendered again
    fine_fallback_inliers: int = 12  # fine not localized: accept its one-shot PnP against the render (the
    #                                  'baseline') with at least this many inliers; 0: never
    obs_confirm_inliers: int = 30    # an observation fix with fewer PnP inliers is tentative: at its XY the agent
    #                                  turns to the goal's yaw and looks (confirm_steps) before it stops
    max_roll_deg: Optional[float] = 20.0  # a goal camera estimate rolled more than this is rejected (photos are
    #                                       taken upright: the free-view goal cameras have roll 0); None: no check
    odometry: str = "combined"       # frames without a pose (agent_pose "none"): the agent tracks itself with this
    #                                  method (iglnav_geo.odometry.Tracker, the commanded action as motion prior).
    # `iglnav odometry-drift --agent explore` (100 steps; tuning apartments 7, 101, 102): combined's ATE 2.08 /
    # 1.94 / 0.85 cm against kiss-icp's 2.43 / 2.40 / 1.03 at the same drift per metre and CPU time; slam 2.99 /
    # 3.50 / 4.02 cm at more cost (map integration)
    fix_min_ncc: Optional[float] = 0.35  # a goal fix (observation, fine, hypothesis) is kept only when the map
    #                                  rendered at it agrees with the whole goal photo: grey-level NCC >= this over
    #                                  the covered pixels (localize.stopper.dense_agreement, fix_check_width px). A
    #                                  photo texture repeated elsewhere gives PnP fixes with the rotation right and
    #                                  the position metres off (held out, session 9: 3 of 13 apartment-13 narrow
    #                                  episodes STOPped 6.5-7.4 m away so). Tuning apartments 7 / 101 (narrow and
    #                                  wide, oracle-walk maps, PnP from agent views near and far): 98 fixes within
    #                                  0.3 m had NCC 0.40, then >= 0.73; 11 fixes > 1 m off -0.37..0.60, 9 of them
    #                                  < 0.35; igl's own maps (9 wide episodes, check logging only): 16 right
    #                                  0.74-0.94, 5 wrong 0.20-0.27. Held out it also refused 3 right fixes on
    #                                  the wide files (0.14 / 0.18 / -0.09; see the README). None: no check
    fix_check_width: int = 80
    disagree_memory_steps: Optional[int] = 20  # a fix within 0.5 m of one the map disagreed with is refused
    #                                  unchecked for this many steps, then checked again against the map as it is
    #                                  then (None: for the rest of the episode, as up to session 10). The map near
    #                                  a goal seen once from afar is thin: tuning apartment-7 wide episode 1, a fix
    #                                  4 cm from the goal got NCC 0.12 at step 103 and its spot refused the 30+
    #                                  observation fixes of 35-65 PnP inliers that followed (steps 245-310)
    fix_min_coverage: float = 0.25  # the map covers less of the render than this: no judgement (the fix stays)
    refine_max_shift_m: float = 0.3  # refine_goal keeps a fine result this close to the estimate it started from
    goal_height_range_m: Optional[tuple] = (0.0, 2.6)  # a goal camera estimate must be this far above the floor
    #                                 (the agent's camera height below its camera); None: no check (a hand-held replay)

    def __post_init__(self):
        for name in ("goal_stop_fraction", "goal_stop_fraction_geodesic"):
            if not 0.0 <= getattr(self, name) < 1.0:
                from iglnav_geo.errors import ConfigError

                raise ConfigError(f"{name} is {getattr(self, name)!r}", name,
                                  "a fraction of the success distance in [0, 1)")

    def to_dict(self) -> dict:
        return asdict(self)


def _goal_image(goal):
    from iglnav_geo.localize.types import GoalImage

    return GoalImage(rgb=goal.rgb, depth=getattr(goal, "depth", None), camera=goal.camera,
                     hfov_hint=getattr(goal, "hfov_hint", None), name=goal.episode_id or "goal")


class IglAgent:
    """``igl`` (all stages) and, with ``use_stopper=False, use_fine=False``, ``frontier``."""

    privileged = False
    needs_frames = True

    def __init__(self, protocol, seed: int = 0, config: Optional[IglConfig] = None, **options):
        self.protocol = protocol
        if config is None:  # options: IglConfig fields, nested configs as dicts (as a --config file gives them)
            from iglnav_geo.config import config_from_dict

            config = config_from_dict(IglConfig, options, "agent options")
        self.config = config
        self.seed = seed
        self._coarse = None

    # ------------------------------------------------------------------ episode
    def reset(self, goal) -> None:
        c = self.config
        self.goal = _goal_image(goal)
        self.navigator = Navigator(self.protocol, _copy_nav(c.navigator))
        self.navigator.frontier_prior_weight = c.frontier_prior_weight  # the prior itself comes from each search
        self.map = None
        if c.use_coarse or c.use_stopper:
            from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig

            self.map = GaussianMap(GaussianMapConfig(weights=c.map_weights, stride=c.map_stride, torch_threads=1))
        self.steps = 0
        self.sa_target = None          # (xy, yaw, z-score, T_world_cam, rank) of the S_a location being visited
        self._visit_pool: list = []    # the last search's best candidates left to visit (visit_candidates)
        self.best_guess = None         # XY of the best coarse candidate, surviving or not (the endgame's target)
        self.sa_arrived_step = None
        self.goal_xy: Optional[np.ndarray] = None
        self.goal_T: Optional[np.ndarray] = None
        self.last_bev_score = None
        self.last_coarse = None
        self.stopper_log: list = []
        self.coarse_log: list = []
        self.fine_log: list = []
        self.obs_log: list = []
        self.goal_source = None        # "fine" | "fine-baseline" | "observation": where goal_T came from
        self.goal_step = None
        self.timing = {"map": [], "coarse": [], "stopper": [], "plan": [], "fine": [], "obs_pnp": [], "track": [],
                       "agree": [], "step": []}
        self._tracker, self._last_action, self.track_status = None, None, {}
        self._matcher = None
        self._goal_inliers = 0
        self.goal_confirmed = False
        self.goal_ncc = None           # the fix check's NCC of the current goal fix (None: not rendered)
        self._last_ncc = None
        self.goal_arrived_step = None
        self.fallback_xy = None        # a tentative goal fix that was not confirmed at its spot (the endgame's answer)
        self.rejected: list = []
        self._rendered_at: list = []  # XY of the observation PnP poses the stopper rendered at
        self._disagreed: list = []    # (XY, step) of goal fixes the map's render disagreed with (fix_min_ncc)
        self.agreement_log: list = []
        self.in_endgame = False        # once begun, the endgame goes on (its window shrinks as the target nears)
        self._endgame_est = None       # (step, target XY, steps needed) of the last estimate

    @property
    def coarse(self):
        if self._coarse is None:
            from iglnav_geo.localize.coarse import CoarseLocalizer

            self._coarse = CoarseLocalizer(weights=self.config.coarse_weights)
        return self._coarse

    # ------------------------------------------------------------------ stages
    def _coarse_search(self) -> None:
        t = time.perf_counter()
        res = self.coarse.search(self.map.embedding(), self.goal)
        self.timing["coarse"].append(time.perf_counter() - t)
        self.last_coarse = res
        sa = np.asarray(res.bev_score, dtype=np.float64)
        self.last_bev_score = (sa, _bev_origin_world(res), res.cell_size)
        looking = self.sa_arrived_step is not None  # being looked around at: kept until confirmed or given up
        if not looking:
            self.sa_target = None
        valid = sa > 0  # S_a is scaled to [0, 1], 0 where no candidate is valid
        if valid.sum() < 4 or not res.candidates:
            return
        mu, sd = float(sa[valid].mean()), float(sa[valid].std())
        self.best_guess = np.array([res.candidates[0].x, res.candidates[0].y])
        z0 = (_sa_at(res, sa, self.best_guess) - mu) / max(sd, 1e-9)
        self.coarse_log.append({"step": self.steps, "xy": self.best_guess.tolist(), "z": float(z0), "best": True})
        targets = []  # best first
        for rank, cand in enumerate(res.candidates):
            xy = np.array([cand.x, cand.y])
            z = (_sa_at(res, sa, xy) - mu) / max(sd, 1e-9)
            if not self.navigator.is_blocked(xy, goals_only=True):
                targets.append((xy, float(cand.yaw), float(z), np.asarray(cand.T_world_cam), rank))
        for t in targets:
            if t[2] >= self.config.sigma_a:  # the paper's rule: the best surviving S_a location
                self._visit_pool = []
                if not looking:
                    self.sa_target = t
                    self.coarse_log.append({"step": self.steps, "xy": t[0].tolist(), "z": t[2]})
                return
        if self.config.frontier_prior_weight > 0:
            self.navigator.frontier_prior = np.array([t[0] for t in targets[:self.config.frontier_prior_top]]) \
                if targets else None
        visits = self.config.visit_candidates if self.config.use_stopper else 0  # frontier: nothing confirms one
        self._visit_pool = [t for t in targets if t[4] < visits]
        if not looking:
            self._next_visit()

    def _next_visit(self) -> None:
        """The next S_a target from the last search's candidates left to visit: the nearest reachable one not
        given up (the pool empties once none is left)."""
        nav = self.navigator
        self._visit_pool = [t for t in self._visit_pool if not nav.is_blocked(t[0], goals_only=True)]
        k = nav.nearest_of(np.array([t[0] for t in self._visit_pool])) if self._visit_pool else None
        if k is None:
            self._visit_pool = []
            return
        self.sa_target = self._visit_pool.pop(k)
        self.coarse_log.append({"step": self.steps, "xy": self.sa_target[0].tolist(), "z": self.sa_target[2],
                                "visit": True})

    def _stopper(self, T_world_cam: np.ndarray, at: str = "agent") -> bool:
        from iglnav_geo.localize.stopper import Stopper, StopperConfig

        t = time.perf_counter()
        dec = Stopper(self.map.gaussians(), StopperConfig(tau=self.config.stopper_tau)).check(self.goal, T_world_cam)
        self.timing["stopper"].append(time.perf_counter() - t)
        self.stopper_log.append({"step": self.steps, "fire": bool(dec.fire), "inliers": int(dec.inliers),
                                 "matches": int(dec.matches), "at": at})
        return bool(dec.fire)

    def _verify_candidates(self, floor_z: float) -> bool:
        """The stopper at the best ``verify_candidates`` coarse candidates' own poses (the map rendered where the
        search puts the goal camera, from wherever the agent stands); the first that fires starts the fine stage
        from its pose. A goal fix from a distance, where the agent's own view of the goal is too oblique or too
        far for observation PnP."""
        if self.last_coarse is None:
            return False
        for cand in self.last_coarse.candidates[:self.config.verify_candidates]:
            T = np.asarray(cand.T_world_cam, dtype=np.float64)
            if self.navigator.is_blocked(T[:2, 3], goals_only=True):
                continue
            if self._stopper(T, at="candidate") and self.config.use_fine and self._fine([T], floor_z):
                return True
        return False

    def _plausible(self, T: np.ndarray, floor_z: float) -> bool:
        """A goal camera estimate is kept only at a plausible height above the floor and inside the explored
        map's extent (a PnP that flips through a wall or lands metres away is not)."""
        if not np.all(np.isfinite(T)):
            return False
        if self.config.max_roll_deg is not None:
            # roll: the camera's x axis out of the ground plane (an upright photo keeps it horizontal, y down)
            x_up, y_up = float(T[2, 0]), float(T[2, 1])
            if abs(x_up) > math.sin(math.radians(self.config.max_roll_deg)) or y_up > 0:
                return False
        if self.config.goal_height_range_m is None:
            return True
        lo, hi = self.config.goal_height_range_m
        return lo <= float(T[2, 3]) - floor_z <= hi

    def _agrees(self, T: np.ndarray, source: str) -> bool:
        """The dense check of a goal fix (``fix_min_ncc``): the map rendered at ``T`` against the whole goal photo.
        A fix within 0.5 m of one that disagreed is refused without rendering again for ``disagree_memory_steps``."""
        c = self.config
        self._last_ncc = None
        if c.fix_min_ncc is None or self.map is None or not len(self.map):
            return True
        xy = np.asarray(T, dtype=np.float64)[:2, 3]
        mem = c.disagree_memory_steps
        if any(np.linalg.norm(xy - p) < 0.5 and (mem is None or self.steps - k < mem) for p, k in self._disagreed):
            return False
        from iglnav_geo.localize.stopper import dense_agreement

        t = time.perf_counter()
        a = dense_agreement(self.map.gaussians(), self.goal, T, c.fix_check_width)
        self.timing["agree"].append(time.perf_counter() - t)
        ok = a["ncc"] is None or a["coverage"] < c.fix_min_coverage or a["ncc"] >= c.fix_min_ncc
        self.agreement_log.append({"step": self.steps, "source": source, "xy": xy.tolist(), "ok": bool(ok),
                                   "coverage": round(a["coverage"], 3),
                                   "ncc": None if a["ncc"] is None else round(a["ncc"], 3)})
        if not ok:
            self._disagreed.append((xy.copy(), self.steps))
        self._last_ncc = None if a["ncc"] is None else float(a["ncc"])
        return ok

    def _set_goal(self, T: np.ndarray, source: str, confirmed: bool = True) -> None:
        self.goal_T = np.asarray(T, dtype=np.float64)
        self.goal_xy = self.goal_T[:2, 3].copy()
        self.goal_source, self.goal_step = source, self.steps
        self.goal_confirmed = bool(confirmed)
        self.goal_ncc = self._last_ncc  # (set by the _agrees call that let this fix through)
        self.goal_arrived_step = None

    def _fine(self, inits: list, floor_z: float) -> bool:
        """The fine stage from each pose of ``inits`` in turn until one localizes (a plausible goal camera)."""
        from iglnav_geo.localize.fine import FineLocalizer

        t = time.perf_counter()
        fine = FineLocalizer(self.map.gaussians())
        best_base = None
        for T0 in inits:
            r = fine.localize(self.goal, np.asarray(T0, dtype=np.float64))
            base = (r.info or {}).get("baseline") or {}
            self.fine_log.append({"step": self.steps, "status": r.status, "confidence": float(r.confidence),
                                  "reason": r.reason, "seconds": float(r.seconds),
                                  "baseline_inliers": int(base.get("inliers", 0))})
            if r.localized and self._plausible(np.asarray(r.T_world_cam), floor_z) and \
                    self._agrees(r.T_world_cam, "fine"):
                self._set_goal(r.T_world_cam, "fine")
                break
            if base.get("T_world_cam") is not None and (best_base is None or base["inliers"] > best_base["inliers"]):
                best_base = base
        if self.goal_xy is None and best_base is not None and self.config.fine_fallback_inliers > 0 and \
                best_base["inliers"] >= self.config.fine_fallback_inliers:
            T = np.asarray(best_base["T_world_cam"], dtype=np.float64)
            if self._plausible(T, floor_z) and self._agrees(T, "fine-baseline"):
                self._set_goal(T, "fine-baseline", confirmed=False)
        self.timing["fine"].append(time.perf_counter() - t)
        return self.goal_xy is not None

    def _render_at_hypothesis(self, T: np.ndarray, floor_z: float) -> bool:
        """A weak observation PnP as a pose to render at (the goal camera's intrinsics, the estimate's own height
        and pitch): the stopper there, then the fine stage from it when it fires (a tentative fix at the PnP pose
        when the fine stage does not localize). Poses within ``hypothesis_spacing_m`` of one already tried are
        skipped."""
        xy = np.asarray(T, dtype=np.float64)[:2, 3]
        if any(np.linalg.norm(xy - p) < self.config.hypothesis_spacing_m for p in self._rendered_at):
            return False
        self._rendered_at.append(xy.copy())
        if not self._stopper(T, at="hypothesis"):
            return False
        if self.config.use_fine and self._fine([T], floor_z):
            return True
        if not self._agrees(T, "hypothesis"):
            return False
        self._set_goal(T, "observation", confirmed=False)
        return True

    def _obs_pnp(self, frame, floor_z: float) -> tuple:
        if self._matcher is None:
            self._matcher = observation_matcher(self.config.obs_matcher, self.config.obs_match_scale, seed=self.seed)
        t = time.perf_counter()
        c = self.config
        least = min(c.obs_min_inliers, c.obs_hypothesis_inliers) if c.obs_hypothesis_inliers > 0 and \
            c.use_stopper else c.obs_min_inliers
        T, entry = pnp_from_observation(self._matcher, frame, self.goal, least)
        self.timing["obs_pnp"].append(time.perf_counter() - t)
        entry["step"] = self.steps
        if entry["inliers"] >= self.config.obs_min_inliers:
            self.obs_log.append(entry)
        if T is not None and not self._plausible(T, floor_z):
            entry["rejected"] = "implausible height"
            return None, 0
        return T, entry.get("pnp_inliers", 0)

    def refine_goal(self) -> Optional[dict]:
        """The fine stage once more from the goal estimate, on the final map (a replay's end: the map then holds
        every frame). Kept when it localizes within ``refine_max_shift_m`` of the estimate; returns its log."""
        if self.goal_T is None or self.map is None or not len(self.map) or not self.config.use_fine:
            return None
        from iglnav_geo.localize.fine import FineLocalizer

        t = time.perf_counter()
        r = FineLocalizer(self.map.gaussians()).localize(self.goal, self.goal_T)
        shift = float(np.linalg.norm(np.asarray(r.T_world_cam)[:3, 3] - self.goal_T[:3, 3]))
        entry = {"step": self.steps, "status": r.status, "confidence": float(r.confidence), "reason": r.reason,
                 "seconds": float(r.seconds), "from": self.goal_source, "shift_m": shift, "final": True}
        self.fine_log.append(entry)
        self.timing["fine"].append(time.perf_counter() - t)
        if r.localized and shift <= self.config.refine_max_shift_m:
            self._last_ncc = self.goal_ncc  # no new fix check here: the refined fix keeps its estimate's score
            self._set_goal(r.T_world_cam, f"fine<-{self.goal_source}")
            entry["kept"] = True
        return entry

    # ------------------------------------------------------------------ acting
    def _track(self, frame):
        """A frame without a pose gets the odometry's: the world is the first frame's camera put upright at the
        protocol's camera height (the mounting is known; heading 0 along +x), the last action the motion prior."""
        from dataclasses import replace as dc_replace

        from iglnav_geo.robot.loop import action_motion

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
        c = self.config
        frame = obs.frame
        if frame.T_world_cam is None:
            frame = self._track(frame)
        nav = self.navigator
        nav.observe(frame, obs.collided)
        if (c.use_coarse or c.use_stopper) and self.steps % c.map_every == 0:
            t = time.perf_counter()
            self.map.integrate(frame)
            self.timing["map"].append(time.perf_counter() - t)
        fine_t = sum(self.timing["fine"])
        floor_z = float(frame.T_world_cam[2, 3]) - self.protocol.camera_height_m
        spinning = bool(nav.queue) and self.steps < 2 * math.pi / self.protocol.turn_angle + 1
        if c.use_coarse and not spinning and self.goal_xy is None and self.map is not None and len(self.map) and \
                (self.steps % c.coarse_every == 0 or self.last_coarse is None):
            self._coarse_search()
            if c.use_stopper and c.verify_candidates:
                self._verify_candidates(floor_z)
        # the raw observation against the goal photo: finds the goal while none is known, and re-localizes it
        # (each new fix replaces a map-derived one: a closer view with real depth is the better estimate)
        if c.obs_pnp and self.steps % c.obs_pnp_every == 0:
            T, n = self._obs_pnp(frame, floor_z)
            if T is not None and self.goal_xy is None and self.navigator.is_blocked(T[:2, 3], goals_only=True):
                T = None  # where a fix was already rejected
            if T is not None and n < c.obs_min_inliers:  # only a pose to render at (obs_hypothesis_inliers)
                if self.goal_xy is None and c.use_stopper and 0 < c.obs_hypothesis_inliers <= n:
                    self._render_at_hypothesis(T, floor_z)
            elif T is not None and (self.goal_source != "observation" or n > self._goal_inliers) and \
                    self._agrees(T, "observation"):
                self._set_goal(T, "observation", confirmed=n >= c.obs_confirm_inliers)
                self._goal_inliers = n
                if not self.goal_confirmed and c.use_stopper and self._stopper(T, at="observation"):
                    self.goal_confirmed = True  # the map rendered at the fix's own pose agrees with the goal photo
        if c.use_stopper and self.goal_xy is None and self.map is not None and len(self.map):
            near = self.sa_target is not None and np.linalg.norm(nav.xy - self.sa_target[0]) < c.near_m
            every = c.stopper_every if c.stopper_every is not None else (0 if c.obs_pnp else 4)
            if (every > 0 and self.steps % every == 0) or near:
                if self._stopper(frame.T_world_cam) and c.use_fine:
                    self._fine([frame.T_world_cam] + ([self.sa_target[3]] if self.sa_target is not None else []),
                               floor_z)
        if self.sa_target is None and self._visit_pool and self.goal_xy is None and not self.in_endgame:
            self._next_visit()
        t = time.perf_counter()
        action = self._decide(nav)
        self.timing["plan"].append(time.perf_counter() - t)
        self.steps += 1
        self.timing["step"].append(time.perf_counter() - t0 - (sum(self.timing["fine"]) - fine_t))
        return action

    def _endgame_window(self, nav, left: int) -> int:
        """Steps before the limit at which the endgame starts: ``endgame_steps``, or more when its target (a
        tentative fix, else the best coarse candidate) is further away than that: 1.5 x its geodesic distance in
        forward steps (turns) + 10, at most 2 x ``endgame_steps``; re-estimated every 10 steps once fewer than
        that many steps are left. On a tuning episode (apartment-7 wide, seed 7, episode 0) the endgame began
        60 steps before the limit, about 8 m of path from a candidate 0.65 m from the goal, and ran out of steps."""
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

    def _decide(self, nav) -> str:
        c = self.config
        if c.give_up_after is not None and self.steps >= c.give_up_after:
            return "stop"
        left = self.protocol.max_steps - self.steps
        explored = c.stop_when_explored and nav.exhausted and self.goal_xy is None and self.sa_target is None
        if explored and self.fallback_xy is None and self.best_guess is None:
            return "stop"
        # explored: the endgame's answer (or STOP) now; else once the steps left only just reach its target
        self.in_endgame = self.in_endgame or explored or left <= self._endgame_window(nav, left)
        endgame = self.in_endgame
        if self.goal_xy is not None:
            sure = c.goal_stop_min_ncc is None or (self.goal_ncc is not None and self.goal_ncc >= c.goal_stop_min_ncc)
            stop_m = None
            if (self.goal_confirmed or endgame) and sure:
                sd, d_xy = self.protocol.success_distance_m, float(np.linalg.norm(nav.xy - self.goal_xy))
                if self.protocol.success_metric == "euclidean_xy":
                    if d_xy <= c.goal_stop_fraction * sd:
                        return "stop"
                else:  # geodesic: the planner's path, to the goal snapped to open floor, and the straight line
                    stop_m = max(nav.config.planner.arrive_m, c.goal_stop_fraction_geodesic * sd)
                    stop_m = stop_m if d_xy <= stop_m else None
            a = nav.step_towards(self.goal_xy, "goal", arrive_m=stop_m)
            if a in MOTIONS:
                return a
            if a == "arrived" or np.linalg.norm(nav.xy - self.goal_xy) < self.protocol.success_distance_m * 0.8:
                if self.goal_confirmed or endgame:
                    return "stop"
                # a tentative fix: face the goal's yaw and look (observation PnP runs on) before stopping
                gyaw = math.atan2(self.goal_T[1, 2], self.goal_T[0, 2])
                err = (gyaw - nav.yaw + math.pi) % (2 * math.pi) - math.pi
                if abs(err) > self.protocol.turn_angle / 2 and self.goal_arrived_step is None:
                    return nav.emit("turn_left" if err > 0 else "turn_right")
                if self.goal_arrived_step is None:
                    self.goal_arrived_step = self.steps
                if self.steps - self.goal_arrived_step < c.confirm_steps:
                    k = self.steps - self.goal_arrived_step
                    return nav.emit("turn_left" if (k // 2) % 2 == 0 else "turn_right")  # look a little aside
                # not confirmed from its own spot: keep it as the endgame's answer, search on
                self.fallback_xy = self.goal_xy.copy()
                self.rejected.append({"step": self.steps, "xy": self.goal_xy.tolist(), "source": self.goal_source})
                nav.give_up(self.goal_xy, "not_confirmed")
            self.goal_xy, self.goal_source = None, None  # the estimate cannot be reached: search on
            self._goal_inliers = 0
        if self.sa_target is not None:
            xy, yaw = self.sa_target[:2]
            a = nav.step_towards(xy, "coarse")
            if a in MOTIONS:
                return a
            if a == "arrived":
                if not c.use_stopper:
                    return "stop"  # frontier baseline: the coarse estimate is its answer
                err = (yaw - nav.yaw + math.pi) % (2 * math.pi) - math.pi
                if abs(err) > self.protocol.turn_angle / 2:
                    return nav.emit("turn_left" if err > 0 else "turn_right")
                if self.sa_arrived_step is None:
                    self.sa_arrived_step = self.steps
                if endgame:
                    return "stop"  # out of time: the coarse estimate is the best answer left
                if self.steps - self.sa_arrived_step < c.confirm_steps:
                    return nav.emit("turn_left")  # look around here while the stopper checks
                nav.give_up(xy, "not_confirmed")
            self.sa_target, self.sa_arrived_step = None, None
        if endgame and (self.fallback_xy is not None or self.best_guess is not None):
            # out of time: a tentative goal fix is a better answer than the coarse search's best candidate
            target = self.fallback_xy if self.fallback_xy is not None else self.best_guess
            a = nav.step_towards(target, "endgame")
            if a in MOTIONS:
                return a
            if a == "arrived":
                return "stop"
            if self.fallback_xy is not None:
                self.fallback_xy = None
            else:
                self.best_guess = None
        return nav.explore()

    # ------------------------------------------------------------------ results
    def report(self) -> dict:
        med = {k: (float(np.median(v)) if v else None) for k, v in self.timing.items()}
        out = {"coarse_targets": self.coarse_log[-50:], "stopper_decisions": self.stopper_log,
               "stopper_fired": any(d["fire"] for d in self.stopper_log), "fine": self.fine_log,
               "observation_matches": self.obs_log[-50:], "goal_localized": self.goal_T is not None,
               "goal_source": self.goal_source, "goal_step": self.goal_step, "goal_confirmed": self.goal_confirmed,
               "goal_ncc": self.goal_ncc,
               "goal_rejected": self.rejected[-20:], "fix_checks": self.agreement_log[-30:],
               "tracking": self.track_status or None,
               "median_seconds": med, "fine_seconds_total": float(sum(self.timing["fine"])),
               "recovery_events": self.navigator.events[-50:]}
        if self.goal_T is not None:
            out["goal_T_world_cam"] = self.goal_T.tolist()
        return out


def _copy_nav(cfg: NavigatorConfig) -> NavigatorConfig:
    import copy

    return copy.deepcopy(cfg)


def _sa_at(res, sa: np.ndarray, xy: np.ndarray) -> float:
    """S_a at world ``xy`` (the cell holding it on the embedding's aligned grid; 0 outside)."""
    p = np.asarray(res.T_align, dtype=np.float64) @ np.array([xy[0], xy[1], 0.0, 1.0])
    ij = np.floor((p[:2] - np.asarray(res.bev_origin)[:2]) / res.cell_size).astype(int)
    if not (0 <= ij[0] < sa.shape[0] and 0 <= ij[1] < sa.shape[1]):
        return 0.0
    return float(sa[ij[0], ij[1]])


def _bev_origin_world(res) -> np.ndarray:
    """World XY of S_a cell (0, 0)'s corner (T_align is a rotation about z and a shift for z-up maps)."""
    Ti = np.linalg.inv(np.asarray(res.T_align, dtype=np.float64))
    p = Ti @ np.array([res.bev_origin[0], res.bev_origin[1], 0.0, 1.0])
    return p[:2]


class MatchOnlyAgent:
    """``match-only`` (SLING-like): frontier exploration; each observation is matched with the goal photo
    (igl's observation matcher, :func:`observation_matcher`) and, with at least ``min_inliers`` geometric
    inliers, the goal camera is solved by RANSAC PnP from the observation's depth (no map rendering); the
    estimate's XY becomes the destination. It matches at igl's rate (every step since session 10: igl's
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
        self.goal = _goal_image(goal)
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


def observation_matcher(kind: str = "sift", scale: float = 1.5, n_features: int = 3000, seed: int = 0):
    """The matcher of raw observations against the goal photo: ``kind`` (orb | sift) at one angular resolution,
    ``scale`` x the observation's (:class:`~iglnav_geo.localize.matching.ResolutionMatcher`; the goal photo's
    features are detected once, ``cache_side="b"``). Offline bench (tuning apartment-7, 48 agent views 0-2 m behind each goal,
    facing it within 30 deg, narrow / wide): the goal photo matched at its own resolution with ORB gave a PnP
    within 0.5 m in 2 / 11 of 24, SIFT 12 / 16, SIFT at the observation's resolution 15 / 17 (most with < 20 PnP
    inliers), SIFT at 1.5x 16 / 19 (13 / 17 with >= 20 inliers), 2x 16 / 19 at twice the cost; 24 views >= 3 m
    from the goal: no wrong PnP for any. ORB's fundamental-matrix inliers on those far views: median 17, SIFT's 10."""
    from iglnav_geo.localize.matching import ResolutionMatcher, make_matcher

    return ResolutionMatcher(make_matcher(kind, n_features=n_features, seed=seed, cache_side="b"), scale=scale)


def pnp_from_observation(matcher, frame, goal, min_inliers: int = 25, reprojection_px: float = 3.0,
                         min_inlier_ratio: float = 0.5) -> tuple[Optional[np.ndarray], dict]:
    """The goal camera from one raw observation, no map: ``matcher`` (:func:`observation_matcher`) matches the
    observation with the goal photo,
    each observation pixel lifted with the observation's own depth (a depth edge, 3x3 spread > 3 %, gives no
    point), then RANSAC PnP (EPnP, ``reprojection_px``) and an LM refinement in the goal camera's intrinsics.
    Returns ``(T_world_cam or None, {"matches", "inliers", "pnp_inliers"})``."""
    import cv2

    from iglnav_geo.localize.fine import goal_camera

    K = np.asarray(goal_camera(goal)[0].K, dtype=np.float64)
    m = matcher.match(frame.rgb, float(frame.camera.fx), goal.rgb, float(K[0, 0]))
    inl = np.asarray(m.inliers, dtype=bool) if len(m) else np.zeros(0, bool)
    entry = {"matches": int(len(m)), "inliers": int(inl.sum())}
    if inl.sum() < min_inliers or frame.depth is None or frame.T_world_cam is None:
        return None, entry
    uv_o, uv_g = np.asarray(m.uv_a)[inl], np.asarray(m.uv_b)[inl]
    cam = frame.camera
    ui = np.clip(np.rint(uv_o).astype(int), 1, [cam.width - 2, cam.height - 2])
    nb = np.stack([frame.depth[ui[:, 1] + dv, ui[:, 0] + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)], 1)
    z = nb[:, 4].astype(np.float64)
    ok = (nb.min(axis=1) > 0) & (nb.max(axis=1) - nb.min(axis=1) < 0.03 * np.maximum(z, 1e-6))
    if ok.sum() < min_inliers:
        return None, entry
    pc = np.stack([(uv_o[ok, 0] - cam.cx) / cam.fx * z[ok], (uv_o[ok, 1] - cam.cy) / cam.fy * z[ok], z[ok]], 1)
    T = np.asarray(frame.T_world_cam, dtype=np.float64)
    pw = pc @ T[:3, :3].T + T[:3, 3]
    q = uv_g[ok].astype(np.float64)
    good, rvec, tvec, idx = cv2.solvePnPRansac(pw, q, K, None, reprojectionError=float(reprojection_px),
                                               iterationsCount=1000, confidence=0.999, flags=cv2.SOLVEPNP_EPNP)
    if not good or idx is None or len(idx) < min_inliers or len(idx) < min_inlier_ratio * len(q):
        return None, entry
    idx = idx.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(pw[idx], q[idx], K, None, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    T_cw = np.eye(4)
    T_cw[:3, :3], T_cw[:3, 3] = R, tvec.ravel()
    entry["pnp_inliers"] = int(len(idx))
    return np.linalg.inv(T_cw), entry


def _require(agent: str, *modules: str) -> None:
    """Fail at construction (one line at the CLI), not in every episode, when a stage is not in this build."""
    import importlib

    from iglnav_geo.errors import ConfigError

    for m in modules:
        try:
            importlib.import_module(m)
        except ModuleNotFoundError as e:
            if e.name and m.startswith(e.name):
                raise ConfigError(f"agent '{agent}' needs {m}, which is not in this build", "agent",
                                  "an agent whose stages are installed (oracle, random)") from None
            raise


def make_igl(protocol, seed: int = 0, **options):
    _require("igl", "iglnav_geo.localize.coarse", "iglnav_geo.localize.stopper", "iglnav_geo.localize.fine")
    return IglAgent(protocol, seed=seed, **options)


def make_frontier(protocol, seed: int = 0, **options):
    _require("frontier", "iglnav_geo.localize.coarse")
    return IglAgent(protocol, seed=seed, **{"use_stopper": False, "use_fine": False, "obs_pnp": False, **options})


def make_explore(protocol, seed: int = 0, **options):
    """Frontier exploration alone (no map, no goal photo used): the floor every other agent stands on."""
    return IglAgent(protocol, seed=seed, **{"use_coarse": False, "use_stopper": False, "use_fine": False,
                                            "obs_pnp": False, **options})


def make_match_only(protocol, seed: int = 0, **options):
    _require("match-only", "iglnav_geo.localize.matching")
    return MatchOnlyAgent(protocol, seed=seed, **options)


__all__ = ["IglAgent", "IglConfig", "MatchOnlyAgent", "make_igl", "make_frontier", "make_match_only", "pose_xy_yaw"]

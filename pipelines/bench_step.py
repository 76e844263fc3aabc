"""``iglnav bench step``: the agent's step latency and where it goes, stage by stage (Gaussian map insertion,
occupancy, planning, rendering, coarse search, feature matching, PnP, ...), at the default resolution (320x240
agent camera, NRNS/free-view protocol).

Measured in the same run on the same episode of ``builtin:apartment-0`` (free-view wide):

* ``igl``: every stage at the agent's default rates (``IglConfig``); per stage medians from the agent's timers;
* ``explore`` (the reference): occupancy + frontiers + FMM only, the part every agent shares;
* the simulator's own render per step (not part of the agent) for scale.

``stage_profile`` (:class:`StageProfiler`, igl): the functions behind each stage are timed per step in CPU time,
exclusive of the stages they call (a stopper's render counts as ``render``, its feature matching as ``features``
/ ``matching``), so the stages add up to the step; ``other`` is the rest of the agent's step. Per stage: the
total, the share of the step time, the mean per step, and the mean over the slowest tenth of the steps
(``p90_steps_ms``: what the tail of the step times is made of).

Targets (2 cores): median ``igl`` step <= 150 ms, step p90 <= 200 ms; a 500-step episode <= 2 min
(``episode_500_s`` is the measured sum of the agent's step times over the steps run, scaled to 500 when fewer were
run, as ``--quick`` does).
"""
from __future__ import annotations

import importlib
import sys
import time
from typing import Optional

import numpy as np

# stage -> the functions timed as that stage ("module:qualified name"); a function a stage calls that belongs to
# another stage is counted there (exclusive times)
STAGES = {
    "occupancy": ("iglnav_geo.navigate.occupancy:OccupancyMap.update",),
    "frontiers": ("iglnav_geo.navigate.frontiers:find_frontiers",),
    "plan_grid": ("iglnav_geo.navigate.planner:plan_grid",),
    "fmm": ("iglnav_geo.navigate.grid:GeodesicField.compute",),
    "path": ("iglnav_geo.navigate.planner:FMMPlanner.next_action",),
    "map_predict": ("iglnav_geo.gaussians.map:GaussianMap.integrate",),
    "map_insert": ("iglnav_geo.gaussians.map:GaussianMap.insert",),
    "map_prune": ("iglnav_geo.gaussians.map:GaussianMap.prune",),
    "map_export": ("iglnav_geo.gaussians.map:GaussianMap.gaussians", "iglnav_geo.localize.views:as_render_gaussians"),
    "embedding": ("iglnav_geo.gaussians.map:GaussianMap.embedding",),
    "coarse": ("iglnav_geo.localize.coarse:CoarseLocalizer.search",),
    "render": ("iglnav_geo.render.rasterize:rasterize",),
    "features": ("iglnav_geo.localize.matching:SiftMatcher._detect", "iglnav_geo.localize.matching:OrbMatcher._detect"),
    "matching": ("iglnav_geo.localize.matching:Matcher.match",),
    "pnp": ("iglnav_geo.localize.pnp:absolute_pose", "iglnav_geo.localize.pnp:solve_pnp"),
    "observation": ("iglnav_geo.navigate.goal:pnp_from_observation",),
    "stopper": ("iglnav_geo.localize.stopper:Stopper.check", "iglnav_geo.localize.stopper:Stopper.__init__"),
    "fix_check": ("iglnav_geo.localize.stopper:dense_agreement",),
    "fine": ("iglnav_geo.localize.fine:FineLocalizer.localize",),
    "odometry": ("iglnav_geo.odometry:Tracker.track",),
}


class StageProfiler:
    """Times the :data:`STAGES` functions per step while active (``with StageProfiler() as prof``): each call's
    time, less that of the timed calls inside it, goes to its stage in the current step's bucket. The functions
    are wrapped where they are defined and wherever a loaded module holds them under their name (``from m import
    f``); leaving the ``with`` puts the originals back. ``next_step()`` closes a step (its buckets and the step's
    wall time)."""

    def __init__(self, stages: Optional[dict] = None, clock=time.perf_counter):
        self.stages = dict(STAGES if stages is None else stages)
        self.clock = clock         # wall time; time.process_time for CPU time (steadier on a shared machine)
        self.steps: list = []      # per step: {stage: seconds}
        self.step_s: list = []     # per step: the wall time given to next_step
        self._bucket: dict = {}
        self._stack: list = []     # child seconds of the timed calls in progress
        self._patches: list = []   # (holder, name, original)

    # ------------------------------------------------------------------ patching
    def __enter__(self) -> "StageProfiler":
        for stage, targets in self.stages.items():
            for target in targets:
                self._wrap(stage, target)
        return self

    def __exit__(self, *exc) -> None:
        for holder, name, orig in reversed(self._patches):
            setattr(holder, name, orig)
        self._patches = []

    def _wrap(self, stage: str, target: str) -> None:
        mod_name, qual = target.split(":")
        try:
            mod = importlib.import_module(mod_name)
        except ImportError:  # an optional stage not installed: not timed
            return
        *owner_path, name = qual.split(".")
        owner = mod
        for part in owner_path:
            owner = getattr(owner, part, None)
        if owner is None or name not in vars(owner):
            return
        raw = vars(owner)[name]
        is_cm = isinstance(raw, (classmethod, staticmethod))
        func = raw.__func__ if is_cm else raw
        timed = self._timed(stage, func)
        self._patches.append((owner, name, raw))
        setattr(owner, name, type(raw)(timed) if is_cm else timed)
        if owner is mod:  # module functions imported by name elsewhere
            for m in list(sys.modules.values()):
                d = getattr(m, "__dict__", None)
                if d is not None and m is not mod and d.get(name) is func:
                    self._patches.append((m, name, func))
                    setattr(m, name, timed)

    def _timed(self, stage: str, func):
        import functools

        @functools.wraps(func)
        def timed(*args, **kw):
            self._stack.append(0.0)
            t0 = self.clock()
            try:
                return func(*args, **kw)
            finally:
                dt = self.clock() - t0
                child = self._stack.pop()
                self._bucket[stage] = self._bucket.get(stage, 0.0) + dt - child
                if self._stack:
                    self._stack[-1] += dt
        return timed

    # ------------------------------------------------------------------ steps
    def next_step(self, step_s: float) -> None:
        """Close a step that took ``step_s`` seconds (of :attr:`clock`)."""
        self.steps.append(self._bucket)
        self.step_s.append(float(step_s))
        self._bucket = {}

    def summary(self) -> dict:
        """Per stage (and ``other``, the rest of the step): ``total_s``, ``share`` of the step time, ``mean_ms``
        per step, ``steps_with`` (steps where it ran), ``p90_steps_ms`` (mean over the slowest tenth of the steps);
        with the step time's median, p90 and max."""
        return profile_summary(self.steps, self.step_s)


def profile_summary(steps: list, step_s: list) -> dict:
    """:meth:`StageProfiler.summary` of per-step stage buckets ``steps`` and step times ``step_s`` (seconds)."""
    t = np.asarray(step_s, np.float64)
    if len(t) == 0:
        return {"steps": 0, "stages": {}}
    names = sorted({k for b in steps for k in b})
    M = np.array([[b.get(k, 0.0) for k in names] for b in steps], np.float64).reshape(len(t), len(names))
    other = np.maximum(t - M.sum(1), 0.0)
    M, names = np.column_stack([M, other]), names + ["other"]
    slow = t >= np.percentile(t, 90)
    total = float(t.sum())
    stages = {}
    for j in np.argsort(-M.sum(0)):
        col = M[:, j]
        stages[names[j]] = {"total_s": float(col.sum()), "share": float(col.sum() / max(total, 1e-12)),
                            "mean_ms": 1e3 * float(col.mean()), "steps_with": int(np.count_nonzero(col > 0)),
                            "p90_steps_ms": 1e3 * float(col[slow].mean())}
    return {"steps": int(len(t)), "step_median_ms": 1e3 * float(np.median(t)),
            "step_p90_ms": 1e3 * float(np.percentile(t, 90)), "step_max_ms": 1e3 * float(t.max()),
            "slowest_tenth_steps": int(slow.sum()), "stages": stages}


def _episode(seed: int = 0):
    """The benchmark's episode: the last (hard) of 3 free-view wide episodes of ``builtin:apartment-0``."""
    from iglnav_geo.sim.episodes import generate_episodes
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene

    pr = get_protocol("freeview-wide")
    scene = load_scene("builtin:apartment-0")
    ep = generate_episodes(scene, pr, 3, seed, scene_id="builtin:apartment-0").episodes[-1]
    return pr, scene, ep


def _run_agent(name: str, steps: int, seed: int = 0, profile: bool = False) -> dict:
    from iglnav_geo.navigate.agents import EpisodeGoal, Observation, make_agent
    from iglnav_geo.pipelines.navigate_eval import runner_module
    from iglnav_geo.sim.motion import Simulator

    pr, scene, ep = _episode(seed)
    sim = Simulator(scene, pr, seed=seed)
    goal, _ = runner_module().goal_for(sim, ep)
    agent = make_agent(name, pr, seed=seed)
    agent.reset(EpisodeGoal(rgb=goal.rgb, camera=goal.camera, protocol=pr, episode_id=ep.episode_id))
    if getattr(agent, "map", None) is not None:
        agent.map.load_predictor()  # once per process, not a step's cost (torch and the weights load)
    frame = sim.reset(ep.start_position, ep.start_yaw)
    collided, render, wall = False, [], []
    prof = StageProfiler(clock=time.process_time) if profile else None
    t_all = time.perf_counter()
    with prof if prof is not None else _Nothing():
        while not sim.done and sim.steps < steps:
            t, c = time.perf_counter(), time.process_time()
            a = agent.act(Observation(frame=frame, step=sim.steps, collided=collided))
            wall.append(time.perf_counter() - t)
            if prof is not None:
                prof.next_step(time.process_time() - c)
            t = time.perf_counter()
            res = sim.step(a)
            render.append(time.perf_counter() - t)
            frame, collided = res.frame, res.collided
    out = _figures(name, agent.timing, wall, render, time.perf_counter() - t_all, int(sim.steps))
    if prof is not None:
        out["stage_profile"] = {"clock": "CPU time of this process (steadier than wall time on a shared machine)",
                                **prof.summary()}
    return out


class _Nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None


def _figures(name: str, timing: dict, wall: list, render: list, wall_s: float, stopped_at: int) -> dict:
    """The agent's step figures from its own timers (``step`` leaves the fine stage out) and the wall times."""
    fine = float(sum(timing.get("fine", [])))
    step = np.asarray(timing["step"])
    w = np.asarray(wall)
    return {"agent": name, "steps": int(len(step)), "step_median_s": float(np.median(step)),
            "step_p90_s": float(np.percentile(step, 90)), "step_max_s": float(step.max()),
            "wall_step_median_s": float(np.median(w)), "wall_step_p90_s": float(np.percentile(w, 90)),
            "fine_total_s": fine, "fine_calls": len(timing.get("fine", [])),
            "stage_median_s": {k: float(np.median(v)) for k, v in timing.items() if v and k not in ("step",)},
            "stage_calls": {k: len(v) for k, v in timing.items()},
            "sim_render_median_s": float(np.median(render)),
            "steps_total_s": float(step.sum()), "wall_s": wall_s,
            "episode_500_s": float(step.sum() * 500.0 / max(len(step), 1)), "stopped_at": stopped_at}


def run(quick: bool = False, threads: int = 1) -> dict:
    """Both agents on the benchmark's episode (500 steps; ``quick``: 80), numba / torch / OpenCV at ``threads``
    (:func:`~iglnav_geo.pipelines.navigate_eval.set_threads`, as ``iglnav navigate`` runs them)."""
    import os

    from iglnav_geo.pipelines.navigate_eval import set_threads

    set_threads(threads)
    steps = 80 if quick else 500
    ref = _run_agent("explore", steps)
    res = {"protocol": "freeview-wide", "scene": "builtin:apartment-0", "agent_camera": "320x240, HFOV 120 deg",
           "cpu_count": os.cpu_count(), "threads": threads, "load_average_1min": os.getloadavg()[0],
           "reference_explore": ref}
    try:
        igl = _run_agent("igl", steps, profile=True)
    except Exception as e:  # a missing stage: report the reference and why igl could not be timed
        res["igl"] = {"error": f"{type(e).__name__}: {e}"}
        return res
    res["igl"] = igl
    res["igl_vs_explore_step"] = igl["step_median_s"] / max(ref["step_median_s"], 1e-9)
    res["meets_150ms_step"] = igl["step_median_s"] <= 0.150
    res["meets_200ms_step_p90"] = igl["step_p90_s"] <= 0.200
    res["meets_2min_episode"] = igl["episode_500_s"] <= 120.0
    return res

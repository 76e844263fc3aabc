"""Stages ``fine`` and ``full`` of ``iglnav eval-localization`` (registered by
:func:`iglnav_geo.pipelines.eval_localization.register_builtin_stages`), and their summary.

- ``fine``: :class:`~iglnav_geo.localize.fine.FineLocalizer` from ``options["init"]``: ``"perturb:0.5m,20deg"``
  perturbs the true pose by a translation and a rotation drawn uniformly up to those bounds in uniformly random
  directions, seeded by ``options["seed"]`` and the goal's name (the same goal gets the same start in every run).
- ``full``: the coarse search first (stage ``coarse``), then the fine stage from its candidates, best first, until
  one is localized (at most ``options["full_candidates"]``).
Both also report the ``baseline``: pycolmap absolute pose (LO-RANSAC + refinement) on the fine stage's first
matches, without re-rendering (computed inside the localizer from the same renders and matches).

Summary (``R.json``): ``{"summary": {goals, median_translation_cm, median_rotation_deg, recall_2cm_2deg,
recall_5cm_5deg, seconds_per_goal}, "baseline": {same keys}, "summary_extra": {...}, "goals": [...]}``. A goal
that is not localized counts as a failure: infinite error (it lowers the recalls, and the medians once more than
half fail). Rotation error: the angle of the relative rotation; translation: the camera centres' distance.
"""
from __future__ import annotations

import math
import re
import time
import zlib
from typing import Optional

import numpy as np

from iglnav_geo.errors import ConfigError
from iglnav_geo.geometry import se3
from iglnav_geo.pipelines.localization_stages import coarse_localizer

FINE_KEYS = ("goals", "median_translation_cm", "median_rotation_deg", "recall_2cm_2deg", "recall_5cm_5deg",
             "seconds_per_goal")
_PERTURB = re.compile(r"^perturb:\s*([0-9.]+)\s*m\s*,\s*([0-9.]+)\s*deg$")


def parse_init(text: Optional[str]):
    """``"perturb:0.5m,20deg"`` -> (0.5 metres, 20 degrees); None / "" / "coarse" -> None (start from coarse);
    ``"stopper"`` -> "stopper" (simulator episodes: from the agent's pose where the stopper first fires)."""
    if text is None or text.strip() in ("", "coarse"):
        return None
    if text.strip() == "stopper":
        return "stopper"
    m = _PERTURB.match(text.strip())
    if not m:
        raise ConfigError(f"init '{text}'", "init", "perturb:<metres>m,<degrees>deg, e.g. perturb:0.5m,20deg, "
                                                    "or stopper (simulator episodes)")
    return float(m.group(1)), float(m.group(2))


def perturb(T: np.ndarray, max_m: float, max_deg: float, rng: np.random.Generator) -> np.ndarray:
    """``T @ exp(xi)``: translation |rho| ~ U(0, max_m), rotation |phi| ~ U(0, max_deg), random directions."""
    xi = np.zeros(6)
    for sl, mag in ((slice(0, 3), rng.uniform(0.0, max_m)), (slice(3, 6), math.radians(rng.uniform(0.0, max_deg)))):
        d = rng.normal(size=3)
        xi[sl] = d / np.linalg.norm(d) * mag
    return np.asarray(T, np.float64) @ se3.se3_exp(xi)


def goal_rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(name.encode())])


def fine_errors(T_est, T_true) -> tuple[float, float]:
    """(translation cm, rotation deg); (inf, inf) without an estimate."""
    if T_est is None:
        return math.inf, math.inf
    dt, dr = se3.pose_error(np.asarray(T_est, np.float64), np.asarray(T_true, np.float64))
    return 100.0 * dt, math.degrees(dr)


def _fine_config(options: dict):
    from iglnav_geo.localize.fine import FineConfig

    return FineConfig.from_dict(options.get("fine") or {}, "fine")


def _run_fine(gaussians, goal, T_init, T_true, options) -> dict:
    from iglnav_geo.localize.fine import FineLocalizer

    t0, c0 = time.perf_counter(), time.process_time()
    res = FineLocalizer(gaussians, _fine_config(options)).localize(goal, T_init)
    return _fine_row(res, T_init, T_true, time.perf_counter() - t0, time.process_time() - c0)


def _fine_row(res, T_init, T_true, sec: float, cpu: float) -> dict:
    """A goal's row from the fine stage's result: errors of the answer (infinite when not localized) and of
    the baseline, the start's error, iterations, timings."""
    ok = res.status == "localized"
    t_cm, r_deg = fine_errors(res.T_world_cam if ok else None, T_true)
    b = res.info.get("baseline") or {}
    b_ok = b.get("status") == "localized"
    bt, br = fine_errors(b.get("T_world_cam") if b_ok else None, T_true)
    first = res.iterations[0].seconds if res.iterations else 0.0
    return {"T_world_cam": res.T_world_cam, "status": res.status, "reason": res.reason,
            "confidence": res.confidence, "translation_cm": t_cm, "rotation_deg": r_deg,
            "init_translation_cm": fine_errors(T_init, T_true)[0], "init_rotation_deg": fine_errors(T_init, T_true)[1],
            "iterations": [r.to_dict() for r in res.iterations], "fine_seconds": sec, "fine_cpu_seconds": cpu,
            "localize_seconds": sec, "localize_cpu_seconds": cpu, "camera": res.info.get("camera"),
            "polish": res.info.get("polish"),
            "dense": {k: v for k, v in (res.info.get("icp") or {}).items() if k != "rounds"} or None,
            "T_matching": res.info.get("T_matching"), "dense_overruled": res.info.get("dense_overruled"),
            "baseline": {"status": b.get("status", "not_run"), "T_world_cam": b.get("T_world_cam"),
                         "translation_cm": bt, "rotation_deg": br, "inliers": b.get("inliers"),
                         "seconds": first + b.get("seconds", 0.0)}}


def stopper_walk(sim, ep, goal, gaussians, approach_m: float = 4.0, step_m: float = 0.5, yaws: int = 4,
                 stopper_options: Optional[dict] = None):
    """The agent's approach to the goal along the episode's oracle path: poses every ``step_m`` over the last
    ``approach_m`` metres, nearest-to-start first, ``yaws`` look-around headings at each (the first along the
    path), the agent's camera height, pitch 0. Yields ``(T_agent, record)`` at every pose where the stopper fires
    (the record: checks made so far, distance left along the path, inliers)."""
    from iglnav_geo.localize.stopper import Stopper, StopperConfig
    from iglnav_geo.sim.motion import camera_pose

    stopper = Stopper(gaussians, StopperConfig(**(stopper_options or {})))
    path = sim.grid.geodesic(ep.goal_position[:2]).grid_path(ep.start_position[:2])
    if len(path) < 2:
        return
    seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    marks = np.arange(max(0.0, seg[-1] - approach_m), seg[-1] + 1e-9, step_m)
    checks, t0 = 0, time.perf_counter()
    for s_ in marks:
        i = int(np.searchsorted(seg, s_).clip(0, len(path) - 1))
        j = min(i + 1, len(path) - 1)
        d = path[j] - path[max(0, j - 1)]
        heading = math.atan2(d[1], d[0]) if np.linalg.norm(d) > 1e-9 else float(ep.goal_yaw)
        pos = np.array([path[i][0], path[i][1], sim.grid.floor_z])
        for k in range(yaws):
            T = camera_pose(pos, heading + 2 * math.pi * k / yaws, sim.protocol.camera_height_m)
            dec = stopper.check(goal, T)
            checks += 1
            if dec.fire:
                yield T, {"checks": checks, "fired_at_m": float(seg[-1] - s_), "inliers": int(dec.inliers),
                          "pose_check": dec.info.get("pose"), "seconds": time.perf_counter() - t0}
                break        # one try per path position: the agent moves on before it asks again


def _scalars(rec: dict) -> dict:
    """The plain numbers and strings of an iteration record (no arrays): what a gate could read."""
    return {k: v for k, v in (rec or {}).items() if isinstance(v, (int, float, str, bool)) or v is None}


def stopper_stage(ctx, goal, T_true, options: dict) -> dict:
    """``--init stopper`` (simulator episodes): the agent walks the oracle approach (:func:`stopper_walk`); each
    time the stopper fires, the fine stage starts from the agent's pose; a goal it does not localize leaves the
    agent walking, up to ``options["stopper_attempts"]`` (default 3) firings. The row is the first localized
    attempt (else the last one) with every attempt listed; ``first_attempt`` scores the first firing alone.
    ``options["stopper"]`` holds StopperConfig fields (``{"tau": 22}``); ``stopper_approach_m``, ``stopper_step_m``
    and ``stopper_yaws`` change the walk (defaults 4 m, 0.5 m, 4 headings)."""
    ep = (ctx.cache.get("episodes") or {}).get(goal.name)
    if ep is None:
        raise ConfigError("init stopper needs simulator episodes", "init", "--episodes F.json.gz, or perturb")
    g = ctx.gaussians()
    attempts, out = [], None
    t0, c0 = time.perf_counter(), time.process_time()
    walk = {k: float(options[f"stopper_{k}"]) for k in ("approach_m", "step_m") if f"stopper_{k}" in options}
    if "stopper_yaws" in options:
        walk["yaws"] = int(options["stopper_yaws"])
    for T_agent, rec in stopper_walk(ep["sim"], ep["episode"], goal, g, stopper_options=options.get("stopper"),
                                     **walk):
        out = _run_fine(g, goal, T_agent, T_true, options)
        attempts.append({**rec, "status": out["status"], "reason": out["reason"],
                         "translation_cm": out["translation_cm"], "rotation_deg": out["rotation_deg"],
                         "seconds": out["localize_seconds"], "cpu_seconds": out["localize_cpu_seconds"],
                         # for distance / consistency gates: the start's true error and the first render's pairs
                         "init_translation_cm": out["init_translation_cm"],
                         "init_rotation_deg": out["init_rotation_deg"],
                         "first_iteration": _scalars((out.get("iterations") or [{}])[0])})
        if out["status"] == "localized" or len(attempts) >= int(options.get("stopper_attempts", 3)):
            break
    if out is None:
        return {"T_world_cam": None, "status": "stopper_silent", "reason": "the stopper never fired",
                "translation_cm": math.inf, "rotation_deg": math.inf, "stopper": {"attempts": []},
                "localize_seconds": 0.0, "localize_cpu_seconds": 0.0,
                "baseline": {"status": "not_run", "translation_cm": math.inf, "rotation_deg": math.inf,
                             "seconds": 0.0}}
    out = dict(out)
    out["stopper"] = {"attempts": attempts, "fired_at_m": attempts[-1]["fired_at_m"],
                      "first_attempt": {k: attempts[0][k] for k in ("status", "translation_cm", "rotation_deg")},
                      "walk_seconds": time.perf_counter() - t0, "walk_cpu_seconds": time.process_time() - c0}
    return out


def replay_firings(attempts: list, max_attempts: int = 3, gate=None, ok_cm: float = 10.0, ok_deg: float = 5.0):
    """Replays a walk's recorded firings (``row["stopper"]["attempts"]``) under another rule: the fine stage runs
    only at firings ``gate(attempt)`` accepts (all when None), at most ``max_attempts`` of them; the walk stops
    at the first localized one (as :func:`stopper_stage`). Exact for the firings the run recorded (a run with more
    ``stopper_attempts`` recorded more). Returns ``{"fired", "used", "ok", "first_ok", "wrong"}``: whether any
    firing passed the gate, the attempts used (each with ``ok``: within ok_cm / ok_deg), whether the outcome /
    the first used firing is within the bounds, and whether a localized outcome is outside them."""
    used = []
    for t in attempts:
        if gate is not None and not gate(t):
            continue
        tc, rd = t.get("translation_cm"), t.get("rotation_deg")
        ok = t.get("status") == "localized" and tc is not None and rd is not None and tc <= ok_cm and rd <= ok_deg
        used.append({**t, "ok": bool(ok)})
        if t.get("status") == "localized" or len(used) >= max_attempts:
            break
    last = used[-1] if used else None
    return {"fired": bool(used), "used": used, "ok": bool(last and last["ok"]),
            "first_ok": bool(used and used[0]["ok"]),
            "wrong": bool(last and last.get("status") == "localized" and not last["ok"])}


def fine_stage(ctx, goal, T_true, options: dict) -> dict:
    init = parse_init(options.get("init", "perturb:0.5m,20deg"))
    if init is None:
        raise ConfigError("stage fine needs a perturbed start", "init", "perturb:<m>m,<deg>deg (or --stage full)")
    if init == "stopper":
        return stopper_stage(ctx, goal, T_true, options)
    T_init = perturb(T_true, init[0], init[1], goal_rng(options.get("seed", 0), goal.name))
    return _run_fine(ctx.gaussians(), goal, T_init, T_true, options)  # the map's Gaussians: not in the timing


def full_stage(ctx, goal, T_true, options: dict) -> dict:
    """The coarse searches, then the fine stage from their candidates
    (:func:`~iglnav_geo.localize.candidates.localize_searches`, as ``iglnav localize``); options
    ``full_candidates`` (3, per search) and ``candidates`` (CandidateConfig fields)."""
    from iglnav_geo.localize.candidates import CandidateConfig, localize_searches, searches_for
    from iglnav_geo.localize.fine import FineLocalizer

    g = ctx.gaussians()   # the map's Gaussians, extracted once per map: not part of the localization's time
    t0, c0 = time.perf_counter(), time.process_time()
    loc = coarse_localizer(ctx, options)
    ccfg = CandidateConfig(**{"max_candidates": int(options.get("full_candidates", 3)),
                              **(options.get("candidates") or {})})
    found = localize_searches(FineLocalizer(g, _fine_config(options)), goal,
                              searches_for(loc, ctx.embedding, goal, ctx.gaussians), ccfg)
    cands = [c.T_world_cam for c in found.runs[0][1].candidates] if found.runs else []
    if found.best is None:
        best = {"T_world_cam": None, "status": "not_localized", "reason": "the coarse search gave no candidate",
                "translation_cm": math.inf, "rotation_deg": math.inf,
                "baseline": {"status": "not_run", "translation_cm": math.inf, "rotation_deg": math.inf,
                             "seconds": 0.0}}
    else:
        best = _fine_row(found.best, np.asarray(found.best_row["T_init"]), T_true, time.perf_counter() - t0,
                         time.process_time() - c0)
    best["coarse_candidates_tried"] = found.tried
    best["coarse_seconds"] = float(sum(r.seconds for _, r in found.runs))
    best["coarse_searches"] = [{"search": n, "seconds": r.seconds, "candidates": [
        fine_errors(c.T_world_cam, T_true) for c in r.candidates]} for n, r in found.runs]
    best["candidates"] = cands
    best["stage_seconds"] = best["localize_seconds"] = time.perf_counter() - t0
    best["localize_cpu_seconds"] = time.process_time() - c0
    return best


def _table(t_cm: np.ndarray, r_deg: np.ndarray, seconds: np.ndarray) -> dict:
    n = len(t_cm)
    if n == 0:
        return {k: (0 if k == "goals" else None) for k in FINE_KEYS}
    med_t, med_r = float(np.median(t_cm)), float(np.median(r_deg))
    return {"goals": n,
            "median_translation_cm": med_t if math.isfinite(med_t) else None,
            "median_rotation_deg": med_r if math.isfinite(med_r) else None,
            "recall_2cm_2deg": float(np.mean((t_cm <= 2.0) & (r_deg <= 2.0))),
            "recall_5cm_5deg": float(np.mean((t_cm <= 5.0) & (r_deg <= 5.0))),
            "seconds_per_goal": float(np.median(seconds))}


def fine_report(rows: list[dict]) -> dict:
    """The result's top-level entries for stages fine / full: summary, baseline (same keys), summary_extra
    (localized fraction, medians over localized goals only, the initial errors)."""
    def col(key, src=None):  # rows hold None for an infinite error (JSON): a failure
        vals = [(r if src is None else (r.get(src) or {})).get(key) for r in rows]
        return np.array([math.inf if v is None else v for v in vals], float)

    # time per goal: the localization itself (wall; CPU in summary_extra), not the map's construction
    sec = np.array([r.get("localize_seconds", r.get("seconds", 0.0)) for r in rows], float)
    cpu = np.array([r.get("localize_cpu_seconds", math.nan) for r in rows], float)
    summary = _table(col("translation_cm"), col("rotation_deg"), sec)
    baseline = _table(col("translation_cm", "baseline"), col("rotation_deg", "baseline"),
                      col("seconds", "baseline"))
    loc = [r for r in rows if r.get("status") == "localized"]
    extra = {"localized_fraction": len(loc) / len(rows) if rows else 0.0,
             "median_translation_cm_localized": float(np.median([r["translation_cm"] for r in loc])) if loc else None,
             "median_rotation_deg_localized": float(np.median([r["rotation_deg"] for r in loc])) if loc else None,
             "median_init_translation_cm": float(np.median(col("init_translation_cm"))) if rows else None,
             "median_init_rotation_deg": float(np.median(col("init_rotation_deg"))) if rows else None,
             "median_iterations": float(np.median([len(r.get("iterations") or []) for r in rows])) if rows else None,
             "seconds_per_goal_mean": float(np.mean(sec)) if rows else None,
             "cpu_seconds_per_goal": float(np.nanmedian(cpu)) if rows and np.isfinite(cpu).any() else None,
             "cpu_seconds_per_goal_mean": float(np.nanmean(cpu)) if rows and np.isfinite(cpu).any() else None,
             "wrong_but_localized": int(sum(1 for r in loc if not (r["translation_cm"] <= 10.0
                                                                    and r["rotation_deg"] <= 5.0))),
             "baseline_localized_fraction": (float(np.mean([(r.get("baseline") or {}).get("status") == "localized"
                                                            for r in rows])) if rows else 0.0)}
    fired = [r for r in rows if r.get("stopper") is not None]
    if fired:
        ok = [r for r in fired if r.get("status") != "stopper_silent"]
        extra["stopper_fired"] = len(ok)
        extra["stopper_silent"] = len(fired) - len(ok)
        t = np.array([math.inf if r.get("translation_cm") is None else r["translation_cm"] for r in ok], float)
        a = np.array([math.inf if r.get("rotation_deg") is None else r["rotation_deg"] for r in ok], float)
        extra["recall_10cm_5deg_stopper_fired"] = float(np.mean((t <= 10.0) & (a <= 5.0))) if ok else None
        f1 = [r["stopper"]["first_attempt"] for r in ok]
        t1 = np.array([math.inf if f["translation_cm"] is None else f["translation_cm"] for f in f1], float)
        a1 = np.array([math.inf if f["rotation_deg"] is None else f["rotation_deg"] for f in f1], float)
        extra["recall_10cm_5deg_first_firing"] = float(np.mean((t1 <= 10.0) & (a1 <= 5.0))) if ok else None
        extra["median_fine_attempts"] = float(np.median([len(r["stopper"]["attempts"]) for r in ok])) if ok else None
        extra["recall_10cm_5deg_all"] = float(np.sum((t <= 10.0) & (a <= 5.0)) / len(fired))
        extra["median_stopper_distance_m"] = (float(np.median([r["stopper"]["fired_at_m"] for r in ok]))
                                              if ok else None)
    return {"summary": summary, "baseline": baseline, "summary_extra": extra}

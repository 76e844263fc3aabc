"""``iglnav demo``: the embedded default, end to end on a built-in apartment.

Steps: build the scene -> generate free-view (narrow) episodes, one per difficulty, and keep the one asked for
(``difficulty``: easy by default, or ``longest``) -> render the goal photo -> run the agent (``igl`` by default:
no privileged input; it maps, searches, matches and stops on its own; ``oracle``, ``frontier``, ``match-only``
on request), taking bird's-eye snapshots of its BEV map, frontiers and coarse activation along the way -> render
the goal camera at the pose the agent estimated, from the agent's own map -> map what the agent saw (its camera
along the path and a look-around at start and end) into a Gaussian map and render the goal camera's TRUE view
from it, compared with the goal photo -> write
``OUT/episodes.json.gz``, ``results.json``, ``goal.png``, ``goal_from_map.png`` (labelled: the goal photo beside
the map's rendering of the same view), ``topdown.png`` (two labelled panels on one 1 m scale bar: the simulator's
navigable grid with the paths, and the Gaussian map seen from above, plus a legend), ``config.json``, ``map/``
(``map.ply`` standard 3DGS, ``embedding.npz``) and ``report.html`` (one self-contained page: goal photo, final
view, render at the goal pose, top-down map, metrics, timings per stage; open it in a browser). With ``rerun``
(a ``.rrd`` path) the agent's frames, the growing map, the trajectory and the goal camera are logged for the rerun
viewer. Nothing is created before the scene loads; a run that fails removes the folder it created.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Optional

DEMO_AGENT = "igl"
DEMO_SCENE = "builtin:apartment-11"
DIFFICULTIES = ("easy", "medium", "hard", "longest")


DEMO_SEED = 1000  # the first free-view file of `iglnav benchmark` (apartment 11, narrow FOV) uses this seed


def run(out: str = "runs/demo", scene: str = DEMO_SCENE, protocol: str = "freeview-narrow",
        seed: int = DEMO_SEED, agent: str = DEMO_AGENT, progress: Optional[Callable] = None,
        rerun: Optional[str] = None, difficulty: str = "easy", agent_options: Optional[dict] = None) -> dict:
    import shutil

    outp = Path(out)
    created = not outp.exists()
    log = None
    if rerun is not None:
        from iglnav_geo.rerun_log import RerunLog

        log = RerunLog(rerun)  # checks the path (and that the SDK is installed) before any work
    try:
        return _run(outp, scene, protocol, seed, agent, progress, log, difficulty, agent_options or {})
    except BaseException:
        if created:  # leave no half-made report (nor an empty folder) behind
            shutil.rmtree(outp, ignore_errors=True)
        raise
    finally:
        if log is not None:
            log.close()


def _run(outp: Path, scene: str, protocol: str, seed: int, agent: str, progress: Optional[Callable],
         log=None, difficulty: str = "easy", agent_options: Optional[dict] = None) -> dict:
    """The demo's steps (module docstring) into ``outp``: the results with the timings per stage."""
    from iglnav_geo.io_utils import atomic_write_json
    from iglnav_geo.navigate.agents import make_agent
    from iglnav_geo.pipelines.episodes import write_png
    from iglnav_geo.pipelines.run_episodes import run_episode
    from iglnav_geo.sim.motion import Simulator
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene

    t0 = time.perf_counter()
    timings = {}
    step = progress or (lambda *_: None)

    pr = get_protocol(protocol)
    sc = load_scene(scene)
    timings["scene_s"] = time.perf_counter() - t0
    step("scene")
    ep = _demo_episode(sc, pr, scene, seed, difficulty, outp / "episodes.json.gz")
    timings["episodes_s"] = time.perf_counter() - t0 - timings["scene_s"]
    step("episode")
    sim = Simulator(sc, pr, seed=seed)
    ag = Snapshots(make_agent(agent, pr, seed=seed, **(agent_options or {})), sim, ep)
    t1 = time.perf_counter()
    run_ = run_episode(sim, ag, ep, where=str(outp / "episodes.json.gz") + ": episodes[0]")
    timings["navigate_s"] = time.perf_counter() - t1
    ag.capture(final=True)
    step("navigate")
    report = ag.report() if hasattr(ag.agent, "report") else {}
    est_T = report.pop("goal_T_world_cam", None)
    localization, est_render = _estimated_goal(ag.agent, ep, est_T, report, outp)
    for k, v in (report.get("median_seconds") or {}).items():
        if v is not None:
            timings[f"agent {k} (median per call)_s"] = v
    field_ = sim.grid.geodesic(ep.goal_position[:2])
    write_png(outp / "goal.png", run_.goal_rgb)
    t2 = time.perf_counter()
    mapping, gaussians, goal_render = map_and_render_goal(sim, run_, ep, outp, log=log)
    timings["map_s"] = time.perf_counter() - t2
    topdown = _topdown(sim.grid, run_, ep, gaussians, field_.grid_path(ep.start_position[:2]))
    write_png(outp / "topdown.png", topdown)
    step("map")
    config = {"scene": scene, "protocol": pr.to_dict(), "seed": seed, "agent": agent, "difficulty": difficulty,
              "agent_options": agent_options or {},
              "agent_config": getattr(getattr(ag.agent, "config", None), "to_dict", dict)(),
              "scene_info": sc.to_dict(), "navgrid": sim.grid.to_dict()}
    results = {"summary": _summary(run_.row, pr, agent), "episodes": [{**run_.row, "agent": report}],
               "mapping": mapping, "localization": localization, "config": config}
    atomic_write_json(outp / "results.json", results)
    atomic_write_json(outp / "config.json", config)
    timings["total_s"] = time.perf_counter() - t0
    final_rgb = sim.sensor.frame(sim.camera_pose(run_.trajectory[-1])).rgb if run_.trajectory else None
    _write_report(outp / "report.html", results, run_, timings, final_rgb, topdown, est_render, goal_render,
                  ag.snapshots)
    return {"out": str(outp), "results": results, "timings": timings,
            "files": sorted(p.name for p in outp.iterdir() if not p.name.startswith("."))}


def _demo_episode(sc, pr, scene: str, seed: int, difficulty: str, path: Path):
    """The episode, as `iglnav episodes SCENE --n 12 --seed SEED` makes them (spread over the difficulties): the
    first of the ``difficulty`` asked for, or the longest; saved alone (id ``0``) to ``path``."""
    from iglnav_geo.sim.episodes import generate_episodes, save_episodes

    eps = generate_episodes(sc, pr, 12, seed, scene_id=scene)
    same = [e for e in eps.episodes if e.difficulty == difficulty]
    best = same[0] if same else max(eps.episodes, key=lambda e: e.geodesic_distance)
    best.episode_id = "0"
    eps.episodes = [best]
    eps.meta.update(requested=1, counts={d: int(d == best.difficulty) for d in eps.meta["counts"]},
                    path_types={t: int(t == best.path_type) for t in ("straight", "curved")}, shortfall={})
    save_episodes(path, eps)
    return eps.episodes[0]


def _topdown(grid, run_, ep, gaussians, shortest, scale: int = 4):
    """The two top-down panels: the navigable grid with the agent's and the ``shortest`` path, and the Gaussian
    map from above with the agent's path."""
    from iglnav_geo.pipelines.episodes import topdown_image

    grid_img = topdown_image(grid, run_.trajectory, ep.start_position, ep.goal_position,
                             ep.goal_camera.T_world_cam, scale=scale, path=shortest)
    map_img = gaussian_topdown(grid, gaussians, scale)
    draw_path(map_img, grid, [st.position[:2] for st in run_.trajectory], scale)
    return topdown_panels(grid_img, map_img, grid.cell / scale)


def _summary(row: dict, pr, agent: str) -> dict:
    """The episode's metrics (:func:`~iglnav_geo.metrics.aggregate` of its row) with the protocol's success rule."""
    from iglnav_geo.metrics import aggregate

    return {**aggregate([row]), "agent": agent, "protocol": pr.name,
            "success_distance_m": pr.success_distance_m, "success_metric": pr.success_metric,
            "stop_required": pr.stop_required,
            "note": "the oracle is privileged: it is given the goal position" if agent == "oracle" else ""}


def _write_report(path: Path, results: dict, run_, timings: dict, final_rgb, topdown, est_render, goal_render,
                  snapshots) -> None:
    """``report.html``: the render at the pose the agent estimated when it has one, else the map's render at the
    true goal pose (its caption says which)."""
    from iglnav_geo.pipelines.demo_report import write_demo_report

    agent, config = results["summary"]["agent"], results["config"]
    if est_render is not None:
        render, caption = est_render, "rendered from the agent's own map at the goal pose it estimated"
    else:
        render = goal_render
        caption = ("rendered from the Gaussian map of the agent's views at the TRUE goal pose ("
                   + ("the oracle does not localize)" if agent == "oracle" else "the agent found no goal pose)"))
    write_demo_report(path, summary=results["summary"], episode_row=run_.row, timings=timings,
                      summary_lines=summary_lines(results),
                      goal_rgb=run_.goal_rgb, final_rgb=final_rgb, topdown_rgb=topdown,
                      goal_render_rgb=render, render_caption=caption, snapshots=snapshots,
                      mapping=results["mapping"], localization=results["localization"],
                      config={k: v for k, v in config.items() if k in ("scene", "seed", "agent", "difficulty")})


class Snapshots:
    """Wraps an agent for the demo: every ``every`` steps (at most ``keep`` times) and at the end, the bird's-eye
    view of that moment (:func:`~iglnav_geo.pipelines.plots.episode_bev`: the agent's BEV map, frontiers,
    the coarse activation, the path so far; the caption names what was drawn). Everything else is the agent's own."""

    def __init__(self, agent, sim, episode, every: int = 15, keep: int = 4):
        self.agent, self.sim, self.episode = agent, sim, episode
        self.every, self.keep = int(every), int(keep)
        self.snapshots: list = []
        self._steps = 0

    def __getattr__(self, name):
        return getattr(self.agent, name)

    def reset(self, goal) -> None:
        self.agent.reset(goal)

    def act(self, obs) -> str:
        a = self.agent.act(obs)
        self._steps += 1
        if self._steps % self.every == 0 and len(self.snapshots) < self.keep:
            self.capture()
        return a

    def capture(self, final: bool = False) -> None:
        from iglnav_geo.pipelines.plots import episode_bev, layers_caption

        T = getattr(self.agent, "goal_T", None)
        img, layers = episode_bev(self.sim.grid, list(self.sim.trajectory), self.episode, self.agent, T)
        self.snapshots.append((f"{'end' if final else 'step'} {self._steps}: {layers_caption(layers)}", img))


def summary_lines(results: dict) -> list[str]:
    """The demo's plain summary, as ``iglnav demo`` prints it and ``report.html`` opens with: the episode and its
    outcome, the goal localization, the map built from the agent's views."""
    s, e, m = results["summary"], results["episodes"][0], results["mapping"]
    scene = (results.get("config") or {}).get("scene", "?")
    who = " (privileged: it is given the goal)" if s["agent"] == "oracle" else ""
    art = "an" if e["difficulty"][:1] in "aeiou" else "a"
    lines = [f"Demo in {scene}, protocol {s['protocol']}: agent {s['agent']}{who} drove {art} {e['difficulty']} "
             f"{e['path_type']} episode, geodesic {e['geodesic_distance']:.2f} m, in {e['steps']} steps over "
             f"{e['path_length']:.2f} m; it {'succeeded' if e['success'] else 'failed'} (SPL {e['spl']:.3f}) and "
             f"ended {e['distance_to_goal']:.2f} m from the goal."]
    loc = results.get("localization") or {}
    if loc.get("goal_localized"):
        lines.append(f"It localized the goal camera (from {loc.get('goal_source')}) "
                     f"{100 * loc['goal_error_xy_m']:.0f} cm from the truth in the ground plane, "
                     f"{loc['goal_error_rotation_deg']:.1f} deg in rotation.")
    elif s["agent"] != "oracle":
        lines.append("It did not localize the goal camera.")
    psnr = "n/a" if m["goal_view_psnr_db"] is None else f"{m['goal_view_psnr_db']:.1f} dB"
    err_m = m["goal_view_median_depth_error_m"]
    derr = "n/a" if err_m is None else f"{100 * err_m:.1f} cm"
    if m.get("goal_view_median_depth_error_centre_depth_m") is not None:
        derr += f" ({100 * m['goal_view_median_depth_error_centre_depth_m']:.1f} cm with the centre depth)"
    lines.append(f"It mapped {m['frames_integrated']} views into {m['gaussians']} Gaussians. Rendered from the map, "
                 f"the goal view is {100 * m['goal_view_coverage']:.0f}% covered, PSNR {psnr}, median depth error "
                 f"{derr}.")
    return lines


def _estimated_goal(agent, episode, est_T, report: dict, outp: Path):
    """(localization table, render of the goal camera at the estimated pose from the agent's own map, or None)."""
    import numpy as np

    from iglnav_geo.pipelines.episodes import write_png
    from iglnav_geo.pipelines.navigate_eval import goal_error

    gc = episode.goal_camera
    loc = {"goal_localized": est_T is not None, "goal_source": report.get("goal_source"),
           "stopper_checks": len(report.get("stopper_decisions") or []),
           "stopper_fired": report.get("stopper_fired")}
    if est_T is None:
        return loc, None
    loc.update({f"goal_error_{k}": v for k, v in goal_error(est_T, gc.T_world_cam).items()})
    gmap = getattr(agent, "map", None)
    if gmap is None or len(gmap) == 0:
        return loc, None
    from iglnav_geo.render import rasterize

    rgb, _, alpha, _ = rasterize(gmap.gaussians(), gc.camera, np.asarray(est_T, np.float64))
    img = (np.clip(np.asarray(rgb), 0, 1) * 255 + 0.5).astype(np.uint8)
    write_png(outp / "goal_at_estimate.png", img)
    return loc, img


def map_and_render_goal(sim, run_, episode, outp: Path, every: Optional[int] = None, spin_deg: float = 30.0,
                        log=None, max_views: int = 120):
    """Integrate the agent's views (every ``every``-th step, plus a 360 deg look-around at the start and the end)
    into a :class:`GaussianMap`, save it to ``outp/map``, render the goal camera from it and compare with the goal
    photo: PSNR over covered pixels, median depth error, coverage. Returns (metrics, the map's Gaussians, the
    render at the goal pose); ``log`` (a :class:`RerunLog`) receives the frames, the growing map and the path."""
    import numpy as np
    import torch

    from iglnav_geo.gaussians.map import GaussianMap
    from iglnav_geo.pipelines.episodes import write_png
    from iglnav_geo.render import rasterize
    from iglnav_geo.sim.motion import AgentState
    from iglnav_geo.sim.sensor import render_rgbd

    every = every or max(2, -(-len(run_.trajectory) // max_views))  # every 2nd step, at most ~max_views views
    states = run_.trajectory[::every]
    for end in (run_.trajectory[0], run_.trajectory[-1]):
        states += [AgentState(end.position.copy(), end.yaw + np.radians(a)) for a in np.arange(0, 360, spin_deg)]
    gmap = GaussianMap()
    for k, st in enumerate(states):
        frame = sim.sensor.frame(sim.camera_pose(st), index=k, timestamp=float(k))
        gmap.integrate(frame)
        if log is not None:
            log.set_step(k)
            log.frame(frame)
            log.trajectory(np.array([s_.position for s_ in states[:k + 1]]) + [0.0, 0.0, 0.05])
            if k % 10 == 0 or k == len(states) - 1:
                log.gaussians(gmap.gaussians())
    files = gmap.save(outp / "map")
    gc = episode.goal_camera
    goal_rgb, goal_depth = render_rgbd(sim.scene, gc.camera, gc.T_world_cam, sim.protocol.max_depth_m)
    with torch.inference_mode():
        g = gmap.gaussians().to_torch()
        T = torch.as_tensor(gc.T_world_cam, dtype=torch.float32)
        rgb, depth, alpha, _ = rasterize(g, gc.camera, T)
        depth_centre = rasterize(g, gc.camera, T, depth_mode="centre")[1].numpy()   # classic 3DGS, for comparison
    rgb = (rgb.clamp(0, 1).numpy() * 255.0 + 0.5).astype(np.uint8)
    depth, alpha = depth.numpy(), alpha.numpy()
    if log is not None:
        log.goal(gc.camera, gc.T_world_cam, goal_rgb)
    write_png(outp / "goal_from_map.png", labelled_row(
        [goal_rgb, rgb], ["goal photo (simulator render)", "rendered from the Gaussian map at the goal pose"]))
    covered = (alpha > 0.5) & (goal_depth > 0)
    if covered.any():
        mse = float(np.mean((rgb[covered].astype(np.float64) - goal_rgb[covered]) ** 2))
        psnr = float(10 * np.log10(255.0 ** 2 / max(mse, 1e-12)))
        depth_err = float(np.median(np.abs(depth[covered] - goal_depth[covered])))
        depth_err_c = float(np.median(np.abs(depth_centre[covered] - goal_depth[covered])))
    else:
        psnr, depth_err, depth_err_c = None, None, None
    return {"frames_integrated": len(states), "gaussians": len(gmap), "map": str(files["map"]),
            "goal_view_coverage": float(covered.mean()), "goal_view_psnr_db": psnr,
            "goal_view_median_depth_error_m": depth_err,
            "goal_view_median_depth_error_centre_depth_m": depth_err_c}, gmap.gaussians(), rgb


# ---------------------------------------------------------------------------------------------------- figures
_FONT = 0  # cv2.FONT_HERSHEY_SIMPLEX
_INK = (30, 30, 30)


def _text(img, text: str, org, scale: float = 0.4, color=_INK) -> None:
    import cv2

    cv2.putText(img, text, (int(org[0]), int(org[1])), _FONT, scale, color, 1, cv2.LINE_AA)


def labelled_row(images, labels, bar: int = 22, scale: float = 0.4):
    """Images side by side (same height), each with its label on a white strip above it."""
    import numpy as np

    h = max(im.shape[0] for im in images)
    cols = []
    for im, label in zip(images, labels):
        col = np.full((h + bar, im.shape[1], 3), 255, np.uint8)
        col[bar:bar + im.shape[0]] = im
        _text(col, label, (4, bar - 7), scale=scale)
        cols.append(col)
    return np.concatenate(cols, axis=1)


def gaussian_topdown(grid, g, scale: int, max_height: float = 1.8):
    """``(H, W, 3)`` the Gaussian map seen from above on the simulator grid's cells (north up): each cell takes
    the colour of its highest Gaussian below ``max_height`` metres (the ceiling cut away); white where the map
    holds nothing."""
    import numpy as np

    img = np.full(grid.shape + (3,), 255, np.uint8)
    means = np.asarray(g.means, np.float64)
    keep = means[:, 2] < max_height
    means, rgb = means[keep], np.asarray(g.rgb, np.float64)[keep]
    j = np.round((means[:, 0] - grid.origin[0]) / grid.cell).astype(np.int64)
    i = np.round((means[:, 1] - grid.origin[1]) / grid.cell).astype(np.int64)
    inside = (i >= 0) & (i < grid.shape[0]) & (j >= 0) & (j < grid.shape[1])
    order = np.argsort(means[inside, 2])  # ascending: the highest is written last and wins
    img[i[inside][order], j[inside][order]] = np.clip(rgb[inside][order] * 255 + 0.5, 0, 255).astype(np.uint8)
    img = np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)
    return np.ascontiguousarray(img[::-1])


def draw_path(img, grid, xy, scale: int, colour=(245, 140, 20)) -> None:
    """Draws the world XY points ``xy`` as a polyline on a north-up picture of ``grid`` (``scale`` px per cell),
    in place."""
    import cv2
    import numpy as np

    if len(xy) < 2:
        return
    f = (np.asarray(xy, np.float64)[:, :2] - grid.origin) / grid.cell * scale + scale / 2
    pts = np.stack([f[:, 0], img.shape[0] - 1 - f[:, 1]], 1).round().astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(img, [pts], False, colour, max(1, scale // 2), cv2.LINE_AA)


def topdown_panels(grid_img, map_img, metres_per_px: float):
    """The two top-down panels with titles, a legend and a 1 m scale bar (north, +y, up in both)."""
    import cv2
    import numpy as np

    row = labelled_row([grid_img, map_img], ["simulator navigable grid (ground truth), paths",
                                             "Gaussian map from above (below 1.8 m), agent path"], bar=28, scale=0.55)
    legend = np.full((64, row.shape[1], 3), 255, np.uint8)
    items = [((235, 235, 235), "navigable"), ((205, 205, 205), "floor"), ((70, 70, 70), "obstacle"),
             ((60, 110, 230), "shortest path"), ((245, 140, 20), "agent path"), ((40, 170, 60), "start"),
             ((220, 40, 40), "goal, arrow: goal camera view")]
    x = 6
    for colour, name in items:
        cv2.rectangle(legend, (x, 8), (x + 16, 24), colour, -1)
        cv2.rectangle(legend, (x, 8), (x + 16, 24), _INK, 1)
        _text(legend, name, (x + 21, 22), scale=0.55)
        x += 21 + int(cv2.getTextSize(name, _FONT, 0.55, 1)[0][0]) + 16
    bar_px = int(round(1.0 / metres_per_px))
    cv2.line(legend, (6, 46), (6 + bar_px, 46), _INK, 3)
    for xe in (6, 6 + bar_px):
        cv2.line(legend, (xe, 39), (xe, 53), _INK, 1)
    _text(legend, f"1 m ({metres_per_px * 100:.1f} cm per pixel); north (+y) up", (14 + bar_px, 52), scale=0.55)
    return np.concatenate([row, legend], axis=0)

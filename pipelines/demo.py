"""``iglnav demo``: the embedded default, end to end on a built-in apartment.

Steps: build ``builtin:apartment-SEED`` -> generate one free-view (narrow) episode (the longest of one easy,
one medium and one hard) -> render the goal photo ->
run the agent (today the ORACLE: it follows the simulator's geodesic field; the IGL agent replaces it when it
exists) -> map what the agent saw (its camera along the path and a look-around at start and end) into a Gaussian
map -> render the goal camera's view from the map and compare it with the goal photo -> write
``OUT/episodes.json.gz``, ``results.json``, ``goal.png``, ``goal_from_map.png``, ``topdown.png``, ``config.json``,
``map/`` (``map.ply`` standard 3DGS, ``embedding.npz``).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Optional

DEMO_AGENT = "oracle"


def run(out: str = "runs/demo", scene: str = "builtin:apartment-0", protocol: str = "freeview-narrow",
        seed: int = 0, agent: str = DEMO_AGENT, progress: Optional[Callable] = None) -> dict:
    from iglnav_geo.io_utils import atomic_write_json
    from iglnav_geo.metrics import aggregate
    from iglnav_geo.navigate.agents import make_agent
    from iglnav_geo.pipelines.episodes import topdown_image, write_png
    from iglnav_geo.sim.episodes import generate_episodes, save_episodes
    from iglnav_geo.sim.motion import Simulator
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.pipelines.run_episodes import run_episode
    from iglnav_geo.sim.scenes import load_scene

    t0 = time.perf_counter()
    timings = {}
    outp = Path(out)
    outp.mkdir(parents=True, exist_ok=True)
    step = progress or (lambda *_: None)

    pr = get_protocol(protocol)
    sc = load_scene(scene)
    timings["scene_s"] = time.perf_counter() - t0
    step("scene")
    eps = generate_episodes(sc, pr, 3, seed, scene_id=scene)  # one per difficulty: keep the longest
    best = max(eps.episodes, key=lambda e: e.geodesic_distance)
    best.episode_id = "0"
    eps.episodes = [best]
    eps.meta.update(requested=1, counts={d: int(d == best.difficulty) for d in eps.meta["counts"]},
                    path_types={t: int(t == best.path_type) for t in ("straight", "curved")}, shortfall={})
    save_episodes(outp / "episodes.json.gz", eps)
    timings["episodes_s"] = time.perf_counter() - t0 - timings["scene_s"]
    step("episode")
    sim = Simulator(sc, pr, seed=seed)
    ag = make_agent(agent, pr, seed=seed)
    t1 = time.perf_counter()
    run_ = run_episode(sim, ag, eps.episodes[0], where=str(outp / "episodes.json.gz") + ": episodes[0]")
    timings["navigate_s"] = time.perf_counter() - t1
    step("navigate")
    ep = eps.episodes[0]
    field_ = sim.grid.geodesic(ep.goal_position[:2])
    write_png(outp / "goal.png", run_.goal_rgb)
    write_png(outp / "topdown.png", topdown_image(sim.grid, run_.trajectory, ep.start_position, ep.goal_position,
                                                  ep.goal_camera.T_world_cam, path=field_.grid_path(
                                                      ep.start_position[:2])))
    t2 = time.perf_counter()
    mapping = map_and_render_goal(sim, run_, ep, outp)
    timings["map_s"] = time.perf_counter() - t2
    step("map")
    summary = {**aggregate([run_.row]), "agent": agent, "protocol": pr.name,
               "success_distance_m": pr.success_distance_m, "success_metric": pr.success_metric,
               "stop_required": pr.stop_required,
               "note": "agent is the privileged oracle until the IGL agent exists" if agent == "oracle" else ""}
    config = {"scene": scene, "protocol": pr.to_dict(), "seed": seed, "agent": agent,
              "scene_info": sc.to_dict(), "navgrid": sim.grid.to_dict()}
    results = {"summary": summary, "episodes": [run_.row], "mapping": mapping, "config": config}
    atomic_write_json(outp / "results.json", results)
    atomic_write_json(outp / "config.json", config)
    timings["total_s"] = time.perf_counter() - t0
    return {"out": str(outp), "results": results, "timings": timings,
            "files": sorted(p.name for p in outp.iterdir() if not p.name.startswith("."))}


def map_and_render_goal(sim, run_, episode, outp: Path, every: int = 2, spin_deg: float = 30.0) -> dict:
    """Integrate the agent's views (every ``every``-th step, plus a 360 deg look-around at the start and the end)
    into a :class:`GaussianMap`, save it to ``outp/map``, render the goal camera from it and compare with the goal
    photo: PSNR over covered pixels, median depth error, coverage."""
    import numpy as np
    import torch

    from iglnav_geo.gaussians.map import GaussianMap
    from iglnav_geo.pipelines.episodes import write_png
    from iglnav_geo.render import rasterize
    from iglnav_geo.sim.motion import AgentState
    from iglnav_geo.sim.sensor import render_rgbd

    states = run_.trajectory[::every]
    for end in (run_.trajectory[0], run_.trajectory[-1]):
        states += [AgentState(end.position.copy(), end.yaw + np.radians(a)) for a in np.arange(0, 360, spin_deg)]
    gmap = GaussianMap()
    for k, st in enumerate(states):
        frame = sim.sensor.frame(sim.camera_pose(st), index=k, timestamp=float(k))
        gmap.integrate(frame)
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
    write_png(outp / "goal_from_map.png", np.concatenate([goal_rgb, rgb], axis=1))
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
            "goal_view_median_depth_error_m": depth_err, "goal_view_median_depth_error_centre_depth_m": depth_err_c}

"""``iglnav bench map``: Gaussian-map integration speed and memory against Open3D's tensor VoxelBlockGrid TSDF.

Measured in one run on the shared 7-Scenes redkitchen frames (300, or 30 with ``quick``):
  - integrate one 640x480 frame at the default subsampling (stride 4, 2 cm voxels): median seconds, untrained
    predictor (geometric base, the network skipped) and the network path (encoder + head evaluated; the cost does
    not depend on the weights' values, so it is measured even when no trained weights are shipped);
  - the whole sequence mapped end to end (frames read, integrated, map saved): seconds;
  - peak RSS of the process and the map's own array bytes;
  - CPU seconds (``time.process_time``) beside every wall time: on a machine shared with other jobs the wall
    times inflate, the CPU times of these single-threaded paths much less (the TSDF reference may use several
    threads, so its CPU time can exceed its wall time);
  - reference: Open3D ``t.geometry.VoxelBlockGrid`` TSDF integration (tsdf, weight, colour; same voxel size,
    same frames): median seconds per frame; ratios are ours / reference.
Held-out views (:func:`view_quality`, key ``held_out_views``), on the validation segment
``7scenes-redkitchen-300-499``: every 5th of frames 0..99 mapped, the colour camera (its own intrinsics, 525.5)
rendered at its true pose (KinectFusion ground truth, ``T_world_depth @ inv(T_colour_depth)``) at 6 frames not in
the map, compared with the real photo (PSNR and SSIM over the pixels where the frame's depth, splatted into the
colour camera, is valid; a hole in a render counts as black), and the median depth error there. Maps: the
default map of unregistered frames (``registration="none"``), of registered frames (``colour_to_depth``, rendered
raw and alpha-normalised; ``depth_to_colour``), the default map of registered frames after
:func:`~iglnav_geo.gaussians.appearance.polish_colours` (``gaussian_polished``, :data:`POLISH_EPOCHS` over the 20
mapped frames), the appearance preset (:mod:`iglnav_geo.gaussians.appearance`), and the reference, an Open3D
``VoxelBlockGrid`` TSDF (1 cm voxels, colour) fused from the same registered frames and ray cast at the same
views, in the same run. Each map reports its cost: Gaussians, integrate / polish seconds per frame, render seconds
per view.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Optional

import numpy as np

from iglnav_geo.errors import DataError


def _data_dir() -> Path:
    root = Path(os.environ.get("IGLNAV_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    p = root / "7scenes-redkitchen"
    if not p.is_dir():
        raise DataError("benchmark data not found", str(p), "the shared 7-Scenes redkitchen folder")
    return p


def _tsdf_reference(frames, voxel: float) -> tuple[list[float], list[float]]:
    import open3d as o3d
    import open3d.core as o3c

    dev = o3c.Device("CPU:0")
    vbg = o3d.t.geometry.VoxelBlockGrid(attr_names=("tsdf", "weight", "color"),
                                        attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
                                        attr_channels=((1), (1), (3)), voxel_size=voxel, block_resolution=16,
                                        block_count=4000, device=dev)
    times, cpu = [], []
    for f in frames:
        t0, c0 = time.perf_counter(), time.process_time()
        K = o3c.Tensor(f.camera.K, o3c.float64)
        E = o3c.Tensor(np.linalg.inv(f.T_world_cam), o3c.float64)
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(f.depth)))
        color = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(f.rgb.astype(np.float32) / 255.0)))
        coords = vbg.compute_unique_block_coordinates(depth, K, E, 1.0, 5.0)
        vbg.integrate(coords, depth, color, K, E, 1.0, 5.0)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return times, cpu


VIEW_SEGMENT = "7scenes-redkitchen-300-499"
VIEW_MAP_FRAMES = range(0, 100, 5)
VIEW_HELD_OUT = (12, 27, 42, 57, 72, 87)
POLISH_EPOCHS = 5   # passes of :func:`~iglnav_geo.gaussians.appearance.polish_colours` over the mapped frames


def _tsdf_views(frames, views, voxel: float = 0.01, max_depth: float = 5.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Colour ``(H, W, 3)`` uint8 and depth ``(H, W)`` ray casts of a colour TSDF fused from ``frames`` at
    ``views`` (camera, T)."""
    import open3d as o3d
    import open3d.core as o3c

    vbg = o3d.t.geometry.VoxelBlockGrid(attr_names=("tsdf", "weight", "color"),
                                        attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
                                        attr_channels=((1), (1), (3)), voxel_size=voxel, block_resolution=16,
                                        block_count=40000, device=o3c.Device("CPU:0"))
    for f in frames:
        K = o3c.Tensor(f.camera.K, o3c.float64)
        E = o3c.Tensor(np.linalg.inv(f.T_world_cam), o3c.float64)
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(f.depth)))
        color = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(f.rgb.astype(np.float32) / 255.0)))
        coords = vbg.compute_unique_block_coordinates(depth, K, E, 1.0, max_depth)
        vbg.integrate(coords, depth, color, K, K, E, 1.0, max_depth)
    hm = vbg.hashmap()
    keys = hm.key_tensor()[hm.active_buf_indices().to(o3c.int64)].numpy()
    block = voxel * 16
    out = []
    for cam, T in views:
        # the blocks in the view's frustum (ray casting every block of the grid stalled Open3D 0.20's range map)
        Tcw = np.linalg.inv(T)
        pc = ((keys + 0.5) * block) @ Tcw[:3, :3].T + Tcw[:3, 3]
        z = np.maximum(pc[:, 2], 1e-6)
        pad = block * cam.fx / np.maximum(pc[:, 2], 0.1)
        u, v = cam.fx * pc[:, 0] / z + cam.cx, cam.fy * pc[:, 1] / z + cam.cy
        sel = ((pc[:, 2] > -block) & (pc[:, 2] < max_depth + block) & (u > -pad) & (u < cam.width + pad)
               & (v > -pad) & (v < cam.height + pad))
        r = vbg.ray_cast(o3c.Tensor(np.ascontiguousarray(keys[sel])), o3c.Tensor(cam.K, o3c.float64),
                         o3c.Tensor(Tcw, o3c.float64), cam.width, cam.height, render_attributes=["depth", "color"],
                         depth_scale=1.0, depth_min=0.1, depth_max=max_depth, weight_threshold=1.0,
                         range_map_down_factor=8)
        out.append(((np.clip(r["color"].numpy(), 0, 1) * 255 + 0.5).astype(np.uint8),
                    r["depth"].numpy().reshape(cam.height, cam.width).astype(np.float32)))
    return out


MAPS = ("gaussian_unregistered", "gaussian_registered", "gaussian_registered_photo",
        "gaussian_registered_depth_to_colour", "gaussian_polished", "gaussian_appearance")


def _score(renders: list, goals: list, masks: list, seconds: dict) -> dict:
    """PSNR / SSIM against the held-out photos and the median depth error, per view and their medians, over the
    ``masks`` (pixels with depth)."""
    from iglnav_geo.image_metrics import psnr, ssim

    p = [psnr(r, g.rgb, m) for (r, _), (g, _), m in zip(renders, goals, masks)]
    s = [ssim(r, g.rgb, m) for (r, _), (g, _), m in zip(renders, goals, masks)]
    # depth: median |rendered - measured| (the frame's depth splatted into the colour camera) where both exist
    de = [float(np.median(np.abs(d - g.depth)[m & (d > 0)])) if np.any(m & (d > 0)) else float("nan")
          for (_, d), (g, _), m in zip(renders, goals, masks)]
    return {"psnr_db": p, "ssim": s, "psnr_median_db": float(np.median(p)), "ssim_median": float(np.median(s)),
            "depth_error_m": de, "depth_error_median_m": float(np.median(de)), "seconds": seconds}


def _render_views(g, views: list, photo: bool) -> list[tuple[np.ndarray, np.ndarray]]:
    """Colour (uint8) and depth renders of the Gaussians ``g`` at ``views`` (camera, T): alpha-normalised
    (``photo``) or raw."""
    if photo:
        from iglnav_geo.gaussians.appearance import render_photo

        return [render_photo(g, cam, T)[:2] for cam, T in views]
    import torch

    from iglnav_geo.render import rasterize

    out = []
    with torch.no_grad():
        for cam, T in views:
            rgb, depth, _, _ = rasterize(g, cam, T)
            out.append(((rgb.clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8), depth.numpy()))
    return out


# view_quality's maps: (name, registration, map: "default" | "appearance" | an earlier entry's map rendered another
# way, polished, rendered alpha-normalised)
VIEW_MAP_RECIPES = (("gaussian_unregistered", "none", "default", False, False),
                    ("gaussian_registered", "colour_to_depth", "default", False, False),
                    ("gaussian_registered_photo", "colour_to_depth", "gaussian_registered", False, True),
                    ("gaussian_registered_depth_to_colour", "depth_to_colour", "default", False, False),
                    ("gaussian_polished", "colour_to_depth", "default", True, True),
                    ("gaussian_appearance", "colour_to_depth", "appearance", False, True))


def view_quality(segment: Optional[Path] = None, quick: bool = False, ground_truth: str = "kinectfusion",
                 maps: tuple = MAPS) -> dict:
    """Held-out-view PSNR / SSIM / depth error of Gaussian maps (``maps``, a subset of :data:`MAPS`) and the TSDF
    reference (see the module docstring)."""
    from iglnav_geo.data import open_dataset

    seg = Path(segment) if segment is not None else _data_dir().parent / VIEW_SEGMENT
    if not seg.is_dir():
        raise DataError("benchmark data not found", str(seg), "the shared 7-Scenes validation segment")
    held = VIEW_HELD_OUT[:3] if quick else VIEW_HELD_OUT
    raw = open_dataset(seg, registration="none", ground_truth=ground_truth)
    goals = [raw.goal_image(i, depth=True) for i in held]
    views = [(g.camera, T) for g, T in goals]
    masks = [g.depth > 0 for g, _ in goals]
    out = {"segment": seg.name, "ground_truth": ground_truth, "map_frames": list(VIEW_MAP_FRAMES),
           "held_out": list(held), "image": f"{views[0][0].width}x{views[0][0].height}",
           "camera_fx": views[0][0].fx, "mask": "pixels with depth (splatted into the colour camera)"}
    built = {}
    for name, reg, make, polish, photo in VIEW_MAP_RECIPES:
        if name not in maps:
            continue
        ds = open_dataset(seg, registration=reg, ground_truth=ground_truth)
        if make in built:  # the same map as an earlier entry, rendered another way
            m, frames, t_map = built[make]
        else:
            m, frames, t_map = _view_map(make, ds)
            if not polish:
                built[name] = (m, frames, t_map)
        out[name] = _view_entry(m, frames, t_map, reg, polish, photo, views, goals, masks)
    ds = open_dataset(seg, registration="colour_to_depth", ground_truth=ground_truth)
    t0 = time.perf_counter()
    renders = _tsdf_views([ds[i] for i in VIEW_MAP_FRAMES], views)
    out["reference_tsdf"] = {**_score(renders, goals, masks, {"fuse_and_cast": time.perf_counter() - t0}),
                             "what": "open3d.t.geometry.VoxelBlockGrid TSDF, 1 cm voxels, colour, ray cast",
                             "registration": "colour_to_depth"}
    ref = out["reference_tsdf"]
    for name in (n for n in MAPS if n in out):
        out[name]["psnr_minus_reference_db"] = out[name]["psnr_median_db"] - ref["psnr_median_db"]
        out[name]["ssim_minus_reference"] = out[name]["ssim_median"] - ref["ssim_median"]
    return out


def _view_map(make: str, ds):
    """A fresh map (the appearance preset, else the default map without a predictor) of the mapped frames of
    ``ds``: (map, frames, seconds)."""
    from iglnav_geo.gaussians.appearance import appearance_map
    from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig

    t0 = time.perf_counter()
    m = appearance_map() if make == "appearance" else GaussianMap(GaussianMapConfig(weights=None))
    frames = [ds[i] for i in VIEW_MAP_FRAMES]
    for f in frames:
        m.integrate(f)
    return m, frames, time.perf_counter() - t0


def _view_entry(m, frames: list, t_map: float, reg: str, polish: bool, photo: bool, views: list, goals: list,
                masks: list) -> dict:
    """One map's row of :func:`view_quality`: the map polished (``polish``), rendered at the views, scored, and its
    cost."""
    from iglnav_geo.gaussians.appearance import polish_colours

    t1 = time.perf_counter()
    extra = {"polish": polish_colours(m, frames, epochs=POLISH_EPOCHS)} if polish else {}
    g = m.gaussians()
    t2 = time.perf_counter()
    renders = _render_views(g, views, photo)
    t3 = time.perf_counter()
    secs = {"map": t_map, "polish": t2 - t1 if polish else 0.0, "render": t3 - t2}
    return {**_score(renders, goals, masks, secs), **extra, "registration": reg, "gaussians": len(g),
            "voxel_size": m.config.voxel_size, "stride": m.config.stride,
            "render": "alpha-normalised" if photo else "raw",
            "cost": {"integrate_s_per_frame": t_map / len(frames),
                     "polish_s_per_frame": secs["polish"] / len(frames),
                     "render_s_per_view": secs["render"] / len(views)}}


def run(quick: bool = False) -> dict:
    """The speed and memory benchmark and the held-out views (module docstring)."""
    import torch

    from iglnav_geo.data import open_dataset
    from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig
    from iglnav_geo.pipelines.map_sequence import peak_rss_mb

    torch.set_num_threads(GaussianMapConfig().torch_threads)
    n = 30 if quick else 300
    data = _data_dir()
    ds = open_dataset(data)
    n = min(n, len(ds))
    frames = [ds[i] for i in range(n)]
    cfg = GaussianMapConfig(weights=None)
    warm = 3

    # ours, untrained (geometric base): per-frame integration
    gmap = GaussianMap(cfg)
    t_untrained, c_untrained = _integrate_timed(gmap, frames)
    n_gauss = len(gmap)
    map_bytes = int(gmap.data[:gmap._n].nbytes)
    # ours, network path (trained weights if shipped, else the same network at its initial weights)
    trained, net = _timing_predictor()
    m_net = GaussianMap(GaussianMapConfig(weights=None), predictor=net)
    t_net, c_net = _integrate_timed(m_net, frames[:min(n, 30 if quick else 60)])
    t_seq, c_seq, seq_gaussians = _sequence_timed(data, n)
    rss_ours = peak_rss_mb()  # before the reference allocates its voxel blocks (the frames are held in memory)
    # reference: Open3D tensor VoxelBlockGrid TSDF on the same frames
    t_ref, c_ref = _tsdf_reference(frames, cfg.voxel_size)

    med = lambda t: float(np.median(t[warm:] if len(t) > warm + 2 else t))  # noqa: E731
    ours, ref, net_s = med(t_untrained), med(t_ref), med(t_net)
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = None
    return {
        "frames": n,
        "image": f"{frames[0].camera.width}x{frames[0].camera.height}",
        "stride": cfg.stride,
        "voxel_size": cfg.voxel_size,
        "gaussians": n_gauss,
        "integrate_untrained_median_s": ours,
        "integrate_network_median_s": net_s,
        "integrate_untrained_median_cpu_s": med(c_untrained),
        "integrate_network_median_cpu_s": med(c_net),
        "network_weights": "shipped" if trained else "none shipped: initial weights (same cost)",
        "sequence_seconds": t_seq,
        "sequence_cpu_seconds": c_seq,
        "sequence_gaussians": seq_gaussians,
        "reference": "open3d.t.geometry.VoxelBlockGrid TSDF integrate (tsdf+weight+colour, same voxel, same frames)",
        "reference_integrate_median_s": ref,
        "reference_integrate_median_cpu_s": med(c_ref),
        "ratio_untrained_vs_reference": ours / ref,
        "ratio_network_vs_reference": net_s / ref,
        "ratio_untrained_vs_reference_cpu": med(c_untrained) / med(c_ref),
        "map_array_mb": map_bytes / 2 ** 20,
        "peak_rss_mb": rss_ours,
        "peak_rss_mb_with_reference": peak_rss_mb(),
        "frames_in_memory_mb": sum(f.rgb.nbytes + f.depth.nbytes for f in frames) / 2 ** 20,
        "torch_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": load,
        "held_out_views": view_quality(quick=quick),
    }


def _integrate_timed(gmap, frames) -> tuple[list[float], list[float]]:
    """Integrates ``frames`` into ``gmap`` one by one: the wall and the CPU seconds of each."""
    times, cpu = [], []
    for f in frames:
        t0, c0 = time.perf_counter(), time.process_time()
        gmap.integrate(f)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return times, cpu


def _timing_predictor():
    """(whether trained weights are shipped, the predictor timed): the shipped one, else the same network at its
    initial weights with a non-zero output layer (seeded), marked trained so that the map evaluates it."""
    import torch

    from iglnav_geo.networks.gaussian_predictor import GaussianPredictor, PredictorConfig, load_predictor

    trained = load_predictor("default")
    net = trained if trained.trained else GaussianPredictor(PredictorConfig())
    torch.manual_seed(0)
    shipped = trained.trained
    if not shipped:
        for p in net.head.out.parameters():  # non-zero output layer: the timing must not depend on it anyway
            torch.nn.init.normal_(p, std=1e-3)
        net.trained = True
    return shipped, net


def _sequence_timed(data: Path, n: int) -> tuple[float, float, int]:
    """The first ``n`` frames mapped end to end (reading frames, integrating, saving) through the runner: wall
    and CPU seconds, and the Gaussians it made."""
    from iglnav_geo.gaussians.map import GaussianMapConfig
    from iglnav_geo.pipelines.map_sequence import MapSequenceConfig
    from iglnav_geo.pipelines.map_sequence import run as map_run

    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), time.process_time()
        summary = map_run(data, tmp, MapSequenceConfig(frames=f"0:{n}", map=GaussianMapConfig(weights=None)))
        t_seq, c_seq = time.perf_counter() - t0, time.process_time() - c0
    return t_seq, c_seq, summary["gaussians"]

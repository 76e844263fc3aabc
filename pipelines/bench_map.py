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
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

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


def run(quick: bool = False) -> dict:
    import torch

    from iglnav_geo.data import open_dataset
    from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig
    from iglnav_geo.networks.gaussian_predictor import GaussianPredictor, PredictorConfig, load_predictor
    from iglnav_geo.pipelines.map_sequence import MapSequenceConfig, peak_rss_mb
    from iglnav_geo.pipelines.map_sequence import run as map_run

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
    t_untrained, c_untrained = [], []
    for f in frames:
        t0, c0 = time.perf_counter(), time.process_time()
        gmap.integrate(f)
        t_untrained.append(time.perf_counter() - t0)
        c_untrained.append(time.process_time() - c0)
    n_gauss = len(gmap)
    map_bytes = int(gmap.data[:gmap._n].nbytes)

    # ours, network path (trained weights if shipped, else the same network at its initial weights)
    trained = load_predictor("default")
    net = trained if trained.trained else GaussianPredictor(PredictorConfig())
    torch.manual_seed(0)
    if not trained.trained:
        for p in net.head.out.parameters():  # non-zero output layer: the timing must not depend on it anyway
            torch.nn.init.normal_(p, std=1e-3)
        net.trained = True
    m_net = GaussianMap(GaussianMapConfig(weights=None), predictor=net)
    n_net = min(n, 30 if quick else 60)
    t_net, c_net = [], []
    for f in frames[:n_net]:
        t0, c0 = time.perf_counter(), time.process_time()
        m_net.integrate(f)
        t_net.append(time.perf_counter() - t0)
        c_net.append(time.process_time() - c0)

    # whole sequence, end to end (reading frames, integrating, saving) through the runner
    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), time.process_time()
        summary = map_run(data, tmp, MapSequenceConfig(frames=f"0:{n}", map=GaussianMapConfig(weights=None)))
        t_seq, c_seq = time.perf_counter() - t0, time.process_time() - c0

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
        "network_weights": "shipped" if trained.trained else "none shipped: initial weights (same cost)",
        "sequence_seconds": t_seq,
        "sequence_cpu_seconds": c_seq,
        "sequence_gaussians": summary["gaussians"],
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
    }

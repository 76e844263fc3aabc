"""Dev: build and cache each goal's map Gaussians (npz) for fast fine-stage iteration."""
import sys, time, pickle
from pathlib import Path
import numpy as np
from iglnav_geo.data import open_dataset
from iglnav_geo.pipelines.eval_localization import EvalConfig, MapBuilder, split_frames
from dataclasses import asdict

data, mapf, goalf, out = sys.argv[1], sys.argv[2], sys.argv[3], Path(sys.argv[4])
gt = sys.argv[5] if len(sys.argv) > 5 else "kinectfusion"
out.mkdir(parents=True, exist_ok=True)
cfg = EvalConfig(map_frames=mapf, goal_frames=goalf, exclude_window=10, map={"voxel_size": 0.01, "stride": 2})
ds = open_dataset(data, ground_truth=gt)
map_idx, per_goal = split_frames(len(ds), mapf, goalf, 10)
t = time.perf_counter()
b = MapBuilder(ds, map_idx, cfg)
print("predict", time.perf_counter() - t, flush=True)
for i, idx in per_goal.items():
    t = time.perf_counter()
    g = b.build(idx).gaussians()
    np.savez(out / f"map-{i:06d}.npz", **{k: np.asarray(v) for k, v in vars(g).items() if v is not None})
    print(i, len(g), time.perf_counter() - t, flush=True)

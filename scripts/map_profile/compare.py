"""Per-integration time of ``GaussianMap`` against a reference implementation (``map.py`` at a git revision,
default the merge base with main), both fed the same recorded agent frames in the same process, alternating
frame by frame so that load changes hit both; then the two final maps are compared Gaussian by Gaussian.

    .venv/bin/python scripts/map_profile/record_frames.py --steps 300 --out /tmp/frames.pkl
    .venv/bin/python scripts/map_profile/compare.py /tmp/frames.pkl --stride 2 --every 2 --json out.json
    .venv/bin/python scripts/map_profile/compare.py ../shared/data/7scenes-redkitchen-300-499 --stride 4 --every 1
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time

import numpy as np


def _reference_module(rev: str):
    src = subprocess.run(["git", "show", f"{rev}:iglnav_geo/gaussians/map.py"], capture_output=True, text=True,
                         check=True).stdout
    path = os.path.join(tempfile.mkdtemp(), "map_reference.py")
    with open(path, "w") as fh:
        fh.write(src)
    spec = importlib.util.spec_from_file_location("map_reference", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["map_reference"] = mod
    spec.loader.exec_module(mod)
    return mod


def _by_voxel(m) -> dict:
    s = m.live_slots()
    order = np.lexsort(m.voxel_key[s].T[::-1])
    s = s[order]
    g = m.gaussians()
    return {"keys": m.voxel_key[s], "data": m.data[s], "first": m.first_seen[s], "last": m.last_seen[s],
            "scales": g.scales[order]}


def main() -> None:
    import torch

    from iglnav_geo.gaussians import map as new

    ap = argparse.ArgumentParser()
    ap.add_argument("frames", help="a pickle from record_frames.py, or a dataset directory (iglnav open_dataset)")
    ap.add_argument("--ref", default="main")
    ap.add_argument("--stride", type=int, default=2)
    ap.add_argument("--every", type=int, default=2, help="integrate every N-th recorded frame (the agent's map_every)")
    ap.add_argument("--json")
    a = ap.parse_args()
    torch.set_num_threads(1)
    ref = _reference_module(a.ref)
    if os.path.isdir(a.frames):
        from iglnav_geo.data import open_dataset

        ds = open_dataset(a.frames)
        frames = [ds[i] for i in range(0, len(ds), a.every)]
    else:
        with open(a.frames, "rb") as fh:
            frames = pickle.load(fh)[::a.every]
    maps = {"ref": ref.GaussianMap(ref.GaussianMapConfig(stride=a.stride, torch_threads=1)),
            "new": new.GaussianMap(new.GaussianMapConfig(stride=a.stride, torch_threads=1))}
    t = {k: [] for k in maps}
    prune = {k: [] for k in maps}
    sizes = []
    for i, f in enumerate(frames):
        for k in (("ref", "new") if i % 2 == 0 else ("new", "ref")):
            t0 = time.perf_counter()
            info = maps[k].integrate(f)
            dt = time.perf_counter() - t0
            (prune[k] if "pruned_opacity" in info else t[k]).append(dt)
        sizes.append(len(maps["new"]))
    A, B = _by_voxel(maps["ref"]), _by_voxel(maps["new"])
    same_keys = A["keys"].shape == B["keys"].shape and bool((A["keys"] == B["keys"]).all())
    out = {"frames": len(frames), "stride": a.stride, "load_average_1min": os.getloadavg()[0],
           "map_size": [len(maps["ref"]), len(maps["new"])], "same_voxels": same_keys,
           "stats_equal": maps["ref"].stats == maps["new"].stats, "stats": maps["new"].stats}
    if same_keys:
        out["max_abs_diff"] = {k: float(np.abs(A[k].astype(np.float64) - B[k]).max()) for k in ("data", "scales")}
        out["ages_equal"] = bool((A["first"] == B["first"]).all() and (A["last"] == B["last"]).all())
    half = len(frames) // 2
    for k in maps:
        tk = np.asarray(t[k])
        out[k] = {"integrate_median_ms": 1e3 * float(np.median(tk)),
                  "integrate_median_ms_second_half": 1e3 * float(np.median(tk[len(tk) // 2:])),
                  "prune_frame_median_ms": 1e3 * float(np.median(prune[k])) if prune[k] else None,
                  "prune_frame_last_ms": 1e3 * prune[k][-1] if prune[k] else None,
                  "mean_ms_all_frames": 1e3 * float(np.mean(t[k] + prune[k])),
                  "total_s": float(sum(t[k]) + sum(prune[k]))}
    out["map_size_at_half"] = sizes[half]
    out["ratio_mean_new_over_ref"] = out["new"]["mean_ms_all_frames"] / out["ref"]["mean_ms_all_frames"]
    print(json.dumps(out, indent=1))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()

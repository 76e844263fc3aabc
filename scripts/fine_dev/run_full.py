"""Dev: the fine part of ``--stage full`` replayed on cached maps (build_maps.py) from the coarse candidates an
``eval-localization --stage full`` run recorded (its R.json; the coarse search does not depend on the fine config),
tried best first until one is localized, as ``full_stage`` does. args: R.json data mapdir [json fine options] [gt]

    .venv/bin/python scripts/fine_dev/run_full.py /tmp/full_kf.json DATA /tmp/maps/tune '{"bootstrap_min_inliers": 10}'
"""
import json
import math
import sys
from pathlib import Path

import numpy as np

from iglnav_geo.data import open_dataset
from iglnav_geo.gaussians.types import Gaussians
from iglnav_geo.localize.fine import FineConfig, FineLocalizer
from iglnav_geo.pipelines.eval_fine import fine_errors

rjson, data, mapdir = json.loads(Path(sys.argv[1]).read_text()), sys.argv[2], Path(sys.argv[3])
opts = json.loads(sys.argv[4]) if len(sys.argv) > 4 else {}
gt = sys.argv[5] if len(sys.argv) > 5 else "kinectfusion"
n_cand = int(rjson["config"]["options"].get("full_candidates", 3))
ds = open_dataset(data, ground_truth=gt)
rows = []
for row in rjson["goals"]:
    i = int(row["frame"])
    z = np.load(mapdir / f"map-{i:06d}.npz")
    g = Gaussians(**{k: z[k] for k in z.files})
    goal, T = ds.goal_image(i, name=row["name"], depth=True)
    T = np.asarray(T, float)
    loc = FineLocalizer(g, FineConfig(**opts))
    tried = []
    for T0 in (row.get("candidates") or [])[:n_cand]:
        r = loc.localize(goal, np.asarray(T0, float))
        tried.append(f"{fine_errors(T0, T)[0]:.0f}cm:{r.status[:3]}:{r.reason[:50]}")
        if r.status == "localized":
            break
    ok = bool(tried) and r.status == "localized"
    tc, rd = fine_errors(r.T_world_cam, T) if ok else (math.inf, math.inf)
    print(f"{i:4d} {'loc' if ok else 'not'} {tc:7.2f} cm {rd:6.2f} deg | " + " | ".join(tried), flush=True)
    rows.append((tc, rd))
a = np.array(rows)
print(f"FULL median {np.median(a[:, 0]):.2f} cm / {np.median(a[:, 1]):.2f} deg, "
      f"r5 {np.mean((a[:, 0] <= 5) & (a[:, 1] <= 5)):.2f} r2 {np.mean((a[:, 0] <= 2) & (a[:, 1] <= 2)):.2f}, "
      f"localized {np.isfinite(a[:, 0]).sum()} of {len(a)}, wrong (localized, > 5 cm or 5 deg) "
      f"{int((np.isfinite(a[:, 0]) & ((a[:, 0] > 5) | (a[:, 1] > 5))).sum())}")

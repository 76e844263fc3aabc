"""Dev: matching pose vs ICP variants against KF and SfM GT. args: data mapdir goalframes opts only"""
import sys, time, json, math
from pathlib import Path
import numpy as np
from iglnav_geo.data import open_dataset
from iglnav_geo.gaussians.types import Gaussians
from iglnav_geo.localize.fine import FineLocalizer, FineConfig, resize_goal
from iglnav_geo.localize.icp import map_points, icp_to_map
from iglnav_geo.pipelines.eval_fine import perturb, goal_rng, fine_errors
from iglnav_geo.data.selection import parse_slice
data, mapdir, goalf = sys.argv[1], Path(sys.argv[2]), sys.argv[3]
opts = json.loads(sys.argv[4]) if len(sys.argv) > 4 else {}
only = [int(x) for x in sys.argv[5].split(",")] if len(sys.argv) > 5 and sys.argv[5] else None
ds = open_dataset(data); dss = open_dataset(data, ground_truth="sfm")
out = []
for i in list(range(len(ds)))[parse_slice(goalf, "g")]:
    if only and i not in only: continue
    z = np.load(mapdir / f"map-{i:06d}.npz"); g = Gaussians(**{k: z[k] for k in z.files})
    goal, T = ds.goal_image(i, name=f"frame-{i:06d}", depth=True); T = np.asarray(T, float)
    Ts = np.asarray(dss.goal_image(i, depth=False)[1], float)
    T0 = perturb(T, 0.5, 20.0, goal_rng(0, goal.name))
    t = time.perf_counter(); r = FineLocalizer(g, FineConfig(**opts)).localize(goal, T0); s = time.perf_counter() - t
    row = {"i": i, "status": r.status, "s": s, "iters": len(r.iterations), "reason": r.reason}
    Tm = np.asarray(r.info.get("T_matching", r.T_world_cam)); Tr = r.T_world_cam
    rgb, depth, cam = resize_goal(goal.rgb, goal.depth, goal.camera, 0.5)
    t = time.perf_counter(); Tq = Tm
    for k in range(2):
        M, N = map_points(g, Tq, cam, 30000); Tq, inf = icp_to_map(depth, cam, M, N, Tq)
    row["s_map_icp"] = time.perf_counter() - t
    b = r.info.get("baseline") or {}
    Tb = b.get("T_world_cam") if b.get("status") == "localized" else None
    for name, TT in (("match", Tm), ("icp_r", Tr), ("icp_m", Tq), ("base", Tb)):
        ok = r.status == "localized" or name == "base"
        row[name + "_kf"] = fine_errors(TT if ok else None, T); row[name + "_sfm"] = fine_errors(TT if ok else None, Ts)
    row["icp_info"] = {k: v for k, v in (r.info.get("icp") or {}).items() if k != "rounds"}
    row["t_iters"] = [round(x["seconds"], 2) for x in r.iterations]
    out.append(row)
    f = lambda e: f"{e[0]:5.2f}/{e[1]:4.2f}"
    print(i, r.status[:3], f"{s:5.1f}s", row["t_iters"], " ".join(f"{n}:{f(row[n+'_kf'])}|{f(row[n+'_sfm'])}" for n in ("match","icp_r","icp_m","base")), r.reason[:50], flush=True)
json.dump(out, open(sys.argv[6] if len(sys.argv) > 6 else "/tmp/w14cmp.json", "w"))
for n in ("match", "icp_r", "icp_m", "base"):
    for gt in ("kf", "sfm"):
        a = np.array([r[f"{n}_{gt}"] for r in out]); t, rr = a[:, 0], a[:, 1]
        print(f"{n:6s} {gt:3s} median {np.median(t):.2f} cm / {np.median(rr):.2f} deg r5 {np.mean((t<=5)&(rr<=5)):.2f} r2 {np.mean((t<=2)&(rr<=2)):.2f}")
print("s/goal median", np.median([r["s"] for r in out]))

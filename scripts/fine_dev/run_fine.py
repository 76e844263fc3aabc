"""Dev: fine stage on cached maps. args: data mapdir goalframes [json fine options] [gt] [nodepth]"""
import sys, time, json, math
from pathlib import Path
import numpy as np
from iglnav_geo.data import open_dataset
from iglnav_geo.gaussians.types import Gaussians
from iglnav_geo.localize.fine import FineLocalizer, FineConfig
from iglnav_geo.pipelines.eval_fine import perturb, goal_rng, fine_errors
from iglnav_geo.data.selection import parse_slice

data, mapdir, goalf = sys.argv[1], Path(sys.argv[2]), sys.argv[3]
opts = json.loads(sys.argv[4]) if len(sys.argv) > 4 else {}
gt = sys.argv[5] if len(sys.argv) > 5 else "kinectfusion"
nodepth = len(sys.argv) > 6 and sys.argv[6] == "nodepth"
only = [int(x) for x in sys.argv[7].split(",")] if len(sys.argv) > 7 else None
ds = open_dataset(data, ground_truth=gt)
rows = []
for i in list(range(len(ds)))[parse_slice(goalf, "g")]:
    if only and i not in only:
        continue
    f = mapdir / f"map-{i:06d}.npz"
    z = np.load(f)
    g = Gaussians(**{k: z[k] for k in z.files})
    goal, T = ds.goal_image(i, name=f"frame-{i:06d}", depth=not nodepth)
    T = np.asarray(T, float)
    import os; pm, pd = (float(x) for x in os.environ.get("PERTURB", "0.5,20").split(","))
    T0 = perturb(T, pm, pd, goal_rng(0, goal.name))
    loc = FineLocalizer(g, FineConfig(**opts))
    t, c = time.perf_counter(), time.process_time()
    r = loc.localize(goal, T0)
    s, cpu = time.perf_counter() - t, time.process_time() - c
    tc, rd = fine_errors(r.T_world_cam, T)
    b = r.info.get("baseline") or {}
    bt, br = fine_errors(b.get("T_world_cam") if b.get("status") == "localized" else None, T)
    its = " ".join(f"{it.get('mode','')[:2]}{it.get('pairs',0)}/{it.get('ransac_inliers',it.get('pnp_inliers',0))}/f{it.get('fresh_inliers')}r{it.get('retry_views',0)}:{it.get('seconds',0):.2f}" for it in r.iterations)
    vf = r.info.get("verify") or {}; ic = r.info.get("icp") or {}; ex = f"verify {vf.get('within')}/{vf.get('pairs')} " + f"icp kept={ic.get('kept')} {ic.get('reason','')} mv={100*ic.get('moved_m',0):.1f}cm {ic.get('seconds',0):.2f}s" if ic else ""
    print(f"{i:4d} {r.status[:3]} {tc:6.2f}cm {rd:5.2f}deg  base {bt:6.2f} {br:5.2f}  {s:5.2f}s {cpu:5.2f}cpu  {its} {ex} {r.reason[:60]}", flush=True)
    rows.append((tc if r.status == 'localized' else math.inf, rd if r.status == 'localized' else math.inf, s, bt, br, cpu))
a = np.array(rows)
def summ(t, r):
    return f"median {np.median(t):.2f} cm / {np.median(r):.3f} deg, r5 {np.mean((t<=5)&(r<=5)):.2f} r2 {np.mean((t<=2)&(r<=2)):.2f} r1 {np.mean((t<=1)&(r<=1)):.2f}"
print("FINE", summ(a[:,0], a[:,1]), f"s/goal median {np.median(a[:,2]):.2f} mean {np.mean(a[:,2]):.2f}; CPU s/goal median {np.median(a[:,5]):.2f} mean {np.mean(a[:,5]):.2f}")
print("BASE", summ(a[:,3], a[:,4]))

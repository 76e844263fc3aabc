"""Coarse search on cached simulator maps (scripts/coarse_sim/build_cache.py): per goal with >= half its view
mapped, one search (verify off, top POOL after NMS, the pool saved next to the cache), then each verification
variant on that pool. The unverified top-5 is exactly what ``iglnav eval-localization --episodes`` gives with the
same CoarseConfig (greedy NMS is prefix-consistent).

Usage: python scripts/coarse_sim/evaluate.py CACHE.pkl[,CACHE2.pkl] LEVEL POOL {default|none|WEIGHTS.pt} \
           '[{"verify": 24}, ...]' ['{"CoarseConfig field": value}']   (NODEPTH=1: goals without depth)"""
import os, sys, json, math, pickle, time, itertools
import numpy as np
import torch
from iglnav_geo.localize.coarse import CoarseConfig, CoarseLocalizer
from iglnav_geo.localize.types import GoalImage
from iglnav_geo.pipelines.eval_localization import pose_errors
torch.set_num_threads(1)

caches = sys.argv[1].split(",")
level = int(sys.argv[2]) if len(sys.argv) > 2 else 2
POOL = int(sys.argv[3]) if len(sys.argv) > 3 else 24
weights = None if (len(sys.argv) > 4 and sys.argv[4] == "none") else (sys.argv[4] if len(sys.argv) > 4 else "default")
variants = json.loads(sys.argv[5]) if len(sys.argv) > 5 else [{}]
extra = json.loads(sys.argv[6]) if len(sys.argv) > 6 else {}
pool_file = f"{'+'.join([caches[0]] + [os.path.basename(c) for c in caches[1:]])}.pool{level}_{POOL}_{str(weights).replace('/', '_')}{'_nodepth' if os.environ.get('NODEPTH') else ''}{os.environ.get('TAG', '')}.pkl"
pools = []
embs = {}
if os.path.exists(pool_file):
    saved = pickle.load(open(pool_file, "rb"))
    for cp in caches:
        for key, sc in pickle.load(open(cp, "rb"))["scenes"].items():
            embs[key] = sc["emb"]
    locs = {}
    for p in saved:
        p["emb"] = embs[p["key"]]
        p["loc"] = locs.setdefault(p["key"], CoarseLocalizer(CoarseConfig(level=level, top_k=POOL, verify=0, **extra), weights=weights))
        pools.append(p)
for cp in ([] if pools else caches):
    C = pickle.load(open(cp, "rb"))
    for key, sc in C["scenes"].items():
        emb = sc["emb"]
        loc = CoarseLocalizer(CoarseConfig(level=level, top_k=POOL, verify=0, **extra), weights=weights)
        for g in sc["goals"]:
            if g["frac"] < 0.5:
                continue
            goal = GoalImage(g["rgb"], None if os.environ.get("NODEPTH") else g["depth"], g["camera"], name=g["name"])
            t0 = time.perf_counter()
            res = loc.search(emb, goal)
            t = time.perf_counter() - t0
            errs = [pose_errors(c.T_world_cam, g["T"]) for c in res.candidates]
            hyps = loc._kernel_cache["hyps"][2]
            pools.append({"key": key, "fov": g["fov"], "emb": emb, "loc": loc, "hyps": hyps, "cands": res.candidates,
                          "errs": errs, "T": g["T"], "t": t})
if not os.path.exists(pool_file):
    pickle.dump([{k: v for k, v in p.items() if k not in ("emb", "loc")} for p in pools], open(pool_file, "wb"))
def summ(rows):
    out = {}
    for fov in ("narrow", "wide"):
        r = [x for x in rows if x[0] == fov]
        if r:
            a = np.array([x[1] for x in r])
            out[fov] = f"n={len(r)} top1<=1m {np.mean(a[:,0]<=1):.0%} 1m30 {np.mean((a[:,0]<=1)&(a[:,1]<=30)):.0%} top5 {np.mean(a[:,2]<=1):.0%} med {np.median(a[:,0]):.2f}"
    return out
base = [(p["fov"], (p["errs"][0][0], p["errs"][0][1], min(e[0] for e in p["errs"][:5]))) for p in pools]
print("coarse (no verify):", summ(base), "pool recall", np.mean([min(e[0] for e in p["errs"]) <= 1 for p in pools]),
      "s/goal", np.mean([p["t"] for p in pools]), flush=True)
for v in variants:
    rows = []
    t0 = time.perf_counter()
    for p in pools:
        loc = p["loc"]
        for k, val in v.items():
            setattr(loc.config, k, val)
        n = v.get("verify", POOL)
        # kidx: recompute from candidates' directions is not stored; use the hypothesis 0 (single camera)
        loc.config.top_k = 5
        out = loc._verify(p["emb"], p["hyps"], p["cands"][:n], [0] * len(p["cands"][:n])) \
            if p["hyps"][0]["kind"] == "depth" else p["cands"][:5]
        loc.config.top_k = POOL
        e = [pose_errors(c.T_world_cam, p["T"]) for c in out]
        rows.append((p["fov"], (e[0][0], e[0][1], min(x[0] for x in e[:5]))))
    print(v, summ(rows), f"{(time.perf_counter()-t0)/len(pools):.2f} s/goal", flush=True)
    for key in sorted({p["key"].split("/")[0] for p in pools}):
        print("   ", key, "verified", summ([r for r, p in zip(rows, pools) if p["key"].startswith(key)]),
              "| unverified", summ([r for r, p in zip(base, pools) if p["key"].startswith(key)]), flush=True)

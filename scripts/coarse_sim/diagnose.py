"""Where the coarse search loses simulator goals, on cached maps (scripts/coarse_sim/build_cache.py): per goal with
>= half its view mapped, one search (top 24 after NMS; its top-1 and top-5 are what evaluate.py and
``iglnav eval-localization --episodes`` give), the rank of the truth's proposal cell (the best coarse cell within
0.5 m of the true camera; P: among the ``proposals``), and the exact score near the truth (free voxels within
0.25 m, directions within 20 deg) against the top-1's (truth>=top: a proposal-stage loss, else a scoring one).

Usage: python scripts/coarse_sim/diagnose.py CACHE.pkl[,CACHE2.pkl] LEVEL ['{"CoarseConfig field": value}']
       (W=none|WEIGHTS.pt: other heads; NODEPTH=1: goals without depth; OUTJ=F.json: the rows)"""
import os, sys, json, math, pickle, time
import numpy as np, torch
from iglnav_geo.localize.coarse import CoarseConfig, CoarseLocalizer, score_at
from iglnav_geo.localize.types import GoalImage
from iglnav_geo.pipelines.eval_localization import pose_errors
torch.set_num_threads(1)
caches = sys.argv[1].split(","); level = int(sys.argv[2]); extra = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
weights = os.environ.get("W", "default"); weights = None if weights == "none" else weights
rows = []
for cp in caches:
    C = pickle.load(open(cp, "rb"))
    for key, sc in C["scenes"].items():
        emb = sc["emb"]
        loc = CoarseLocalizer(CoarseConfig(level=level, top_k=24, **extra), weights=weights)
        Ta = np.asarray(emb["T_align"])
        for g in sc["goals"]:
            if g["frac"] < 0.5: continue
            goal = GoalImage(g["rgb"], None if os.environ.get("NODEPTH") else g["depth"], g["camera"], name=g["name"])
            t0 = time.process_time()
            res = loc.search(emb, goal)
            t = time.process_time() - t0
            errs = [pose_errors(c.T_world_cam, g["T"]) for c in res.candidates]
            p_al = Ta[:3, :3] @ g["T"][:3, 3] + Ta[:3, 3]; d_al = Ta[:3, :3] @ g["T"][:3, 2]
            # proposal rank of the truth: recompute the proposal pass (cached)
            c = loc.config; vc = 2 * c.voxel; Lc = (c.kernel_size // 2) // 2 * 2 + 1
            co = loc.activation(emb, goal, method="fft", tag="proposal", dirs=loc.proposal_dirs, voxel=vc, L=Lc)
            cb = co["A"].max(0).values.numpy(); org = co["grid"]["origin"]
            fine, S = loc._scene(emb, c.voxel)
            free_c = np.floor((fine["origin"] + (np.argwhere(~fine["occ"]) + 0.5) * c.voxel - org) / vc).astype(int)
            free_c = free_c[np.all((free_c >= 0) & (free_c < cb.shape), 1)]
            valid = np.zeros(cb.shape, bool); valid[tuple(free_c.T)] = True
            cbv = np.where(valid, cb, -np.inf)
            cells = np.argwhere(valid); cen = org + (cells + 0.5) * vc
            near = np.linalg.norm(cen - p_al, axis=1) <= 0.5
            order = np.argsort(-cbv.reshape(-1)); rank = np.empty(cbv.size, int); rank[order] = np.arange(cbv.size)
            flat = np.ravel_multi_index(tuple(cells.T), cb.shape)
            r_truth = int(rank[flat[near]].min()) if near.any() else -1
            prop_hit = 0 <= r_truth < c.proposals
            # exact fine score at fine free voxels within 0.3 m of truth, best over all directions
            K, mass = loc.kernels(goal, fine["feature_dim"])[:2]
            fv = np.argwhere(~fine["occ"]); fc = fine["origin"] + (fv + 0.5) * c.voxel
            fsel = fv[np.linalg.norm(fc - p_al, axis=1) <= 0.25]
            if len(fsel):
                A = score_at(S, K, fsel) / torch.from_numpy(mass.astype(np.float32))[:, None]
                dir_ok = loc.dirs @ d_al >= math.cos(math.radians(20))
                s_truth = float(A[torch.from_numpy(dir_ok)].max()) if dir_ok.any() else float("nan")
            else:
                s_truth = float("nan")
            rows.append({"key": key, "fov": g["fov"], "e1": errs[0][0], "a1": errs[0][1], "e5": min(e[0] for e in errs[:5]),
                         "e24": min(e[0] for e in errs), "rank": r_truth, "prop_hit": prop_hit, "s_top": res.candidates[0].score, "s_truth": s_truth, "t": t})
            r = rows[-1]
            print(f"{key:35s} {g['name']:12s} e1 {r['e1']:.2f} a1 {r['a1']:.0f} e5 {r['e5']:.2f} e24 {r['e24']:.2f} prop_rank {r_truth} {'P' if prop_hit else '-'} s_top {r['s_top']:.3f} s_truth {s_truth:.3f} t {t:.1f}", flush=True)
def summ(rs):
    a = lambda k: np.array([r[k] for r in rs])
    return f"n={len(rs)} top1 {np.mean(a('e1')<=1):.0%} 1m30 {np.mean((a('e1')<=1)&(a('a1')<=30)):.0%} top5 {np.mean(a('e5')<=1):.0%} top24 {np.mean(a('e24')<=1):.0%} prop_hit {np.mean(a('prop_hit')):.0%} truth>=top {np.mean(a('s_truth')>=a('s_top')-1e-6):.0%} cpu {np.mean(a('t')):.1f}s"
for fov in ("narrow", "wide"):
    print("SUMMARY", fov, summ([r for r in rows if r["fov"] == fov]))
if os.environ.get("OUTJ"): json.dump(rows, open(os.environ["OUTJ"], "w"))

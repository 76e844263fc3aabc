"""How much a feature matcher can see in a scene source: ORB inliers between a goal photo and a nearby view.

The measure: ORB (3000 features), Lowe ratio 0.8, fundamental-matrix RANSAC at 2 px; the
number of RANSAC inliers per image pair, median per source.

Sources:
* ``builtin:apartment-SEED``: free-view goal photos of generated episodes, each against the view of the same
  camera 1 m behind it along its optical axis (no map involved). Where a wall stands less than 1 m behind the
  goal, the step back shrinks (0.6, then 0.3 m) until the view still sees what the goal sees (its central depth
  grows by about the step); otherwise the pair would compare the goal with the far side of a wall;
* a mesh (the Replica office0 scan): the same test, goals from generated episodes;
* a real RGB-D folder (7-Scenes): colour frames ``gap`` apart.
"""
from __future__ import annotations

from typing import Optional

import numpy as np


def orb_inliers(img_a: np.ndarray, img_b: np.ndarray, n_features: int = 3000, ratio: float = 0.8,
                ransac_px: float = 2.0) -> int:
    """RANSAC inliers of a fundamental matrix fitted to ratio-tested ORB matches between two RGB images."""
    import cv2

    orb = cv2.ORB_create(nfeatures=n_features)
    ga = cv2.cvtColor(np.ascontiguousarray(img_a), cv2.COLOR_RGB2GRAY)
    gb = cv2.cvtColor(np.ascontiguousarray(img_b), cv2.COLOR_RGB2GRAY)
    ka, da = orb.detectAndCompute(ga, None)
    kb, db = orb.detectAndCompute(gb, None)
    if da is None or db is None or len(ka) < 8 or len(kb) < 8:
        return 0
    knn = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(da, db, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if len(good) < 8:
        return 0
    pa = np.float32([ka[m.queryIdx].pt for m in good])
    pb = np.float32([kb[m.trainIdx].pt for m in good])
    F, mask = cv2.findFundamentalMat(pa, pb, cv2.FM_RANSAC, ransac_px, 0.999)
    return 0 if mask is None else int(mask.sum())


def _behind(T: np.ndarray, metres: float) -> np.ndarray:
    T2 = np.array(T, dtype=np.float64)
    T2[:3, 3] -= metres * T2[:3, 2]
    return T2


def orb_keypoints(img: np.ndarray, n_features: int = 3000) -> int:
    """ORB keypoints detected in an RGB image (a bare wall gives a handful)."""
    import cv2

    g = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    return len(cv2.ORB_create(nfeatures=n_features).detect(g, None))


def _central_depth(depth: np.ndarray) -> float:
    h, w = depth.shape
    c = depth[h // 3: 2 * h // 3, w // 3: 2 * w // 3]
    c = c[c > 0]
    return float(np.median(c)) if c.size else 0.0


def scene_pairs(scene_spec: str, n: int = 20, seed: int = 0, protocol: str = "freeview-wide",
                behind_m: float = 1.0, keypoints: Optional[list] = None) -> list[int]:
    """Inliers of ``n`` episode goal photos of ``scene_spec`` against the view up to ``behind_m`` behind each
    (see the module doc). ``keypoints``, when a list, receives each goal photo's ORB keypoint count."""
    from iglnav_geo.sim.episodes import generate_episodes
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene
    from iglnav_geo.sim.sensor import render_rgbd

    pr = get_protocol(protocol)
    scene = load_scene(scene_spec)
    eps = generate_episodes(scene, pr, n, seed, scene_id=scene_spec)
    out = []
    for ep in eps.episodes:
        gc = ep.goal_camera
        a, da = render_rgbd(scene, gc.camera, gc.T_world_cam, pr.max_depth_m)
        za = _central_depth(da)
        for step in (behind_m, 0.6 * behind_m, 0.3 * behind_m):
            b, db = render_rgbd(scene, gc.camera, _behind(gc.T_world_cam, step), pr.max_depth_m)
            if _central_depth(db) >= za + 0.7 * step:
                break
        out.append(orb_inliers(a, b))
        if keypoints is not None:
            keypoints.append(orb_keypoints(a))
    return out


def real_pairs(folder: str, gap: int = 12, n: int = 20, step: Optional[int] = None,
               keypoints: Optional[list] = None) -> list[int]:
    """Inliers of colour frames ``gap`` apart in an RGB-D folder (any reader ``iglnav info`` knows);
    ``keypoints``, when a list, receives the first frame's ORB keypoint count of each pair."""
    from iglnav_geo.data import open_dataset

    ds = open_dataset(folder)
    total = len(ds)
    step = step or max(1, (total - gap) // n)
    out = []
    for i in range(0, total - gap, step)[:n]:
        out.append(orb_inliers(ds[i].rgb, ds[i + gap].rgb))
        if keypoints is not None:
            keypoints.append(orb_keypoints(ds[i].rgb))
    return out


BARE_KEYPOINTS = 150  # a goal photo with fewer ORB keypoints than this shows (nearly) a bare surface


def measure(sources: dict, n: int = 20, seed: int = 0, progress=None) -> dict:
    """``sources``: name -> scene spec or ``real:FOLDER``. Returns name -> {median, mean, min, max, pairs,
    values, bare_fraction (goal photos under ``BARE_KEYPOINTS`` ORB keypoints), keypoints_median}."""
    res = {}
    for name, spec in sources.items():
        kp: list = []
        if spec.startswith("real:"):
            vals = real_pairs(spec[5:], n=n, keypoints=kp)
        else:
            vals = scene_pairs(spec, n=n, seed=seed, keypoints=kp)
        v = np.asarray(vals, dtype=np.float64)
        k = np.asarray(kp, dtype=np.float64)
        res[name] = {"source": spec, "pairs": int(len(v)), "median": float(np.median(v)) if len(v) else None,
                     "mean": float(v.mean()) if len(v) else None, "min": int(v.min()) if len(v) else None,
                     "max": int(v.max()) if len(v) else None, "values": [int(x) for x in v],
                     "bare_fraction": float((k < BARE_KEYPOINTS).mean()) if len(k) else None,
                     "keypoints_median": float(np.median(k)) if len(k) else None}
        if progress is not None:
            progress(name)
    return res


def _shared_data():
    import os
    from pathlib import Path

    return Path(os.environ.get("IGLNAV_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))


def run(quick: bool = False) -> dict:
    """``iglnav bench texture``: the measure per scene source, beside real 7-Scenes frames where the shared data is
    present (Replica office0 too). Each source also gets its median over the real median (``ratio_to_real``)."""
    root = _shared_data()
    sources = {"apartment-3": "builtin:apartment-3", "apartment-11": "builtin:apartment-11"}
    if not quick:
        sources["apartment-5"] = "builtin:apartment-5"
    replica = root / "replica-office0" / "office0_mesh.ply"
    if replica.is_file():
        sources["replica-office0"] = str(replica)
    real = root / "7scenes-redkitchen-300-499"
    if real.is_dir():
        sources["7scenes-300-499 (real, 12 frames apart)"] = f"real:{real}"
    n = 6 if quick else 20
    res = measure(sources, n=n)
    ref = next((v["median"] for k, v in res.items() if v["source"].startswith("real:")), None)
    for v in res.values():
        v["ratio_to_real"] = (v["median"] / ref) if ref and v["median"] is not None else None
        del v["values"]
    return {"measure": f"ORB 3000, ratio 0.8, F-matrix RANSAC 2 px; {n} pairs per source; bare = a goal photo "
                       f"with < {BARE_KEYPOINTS} ORB keypoints", "sources": res}

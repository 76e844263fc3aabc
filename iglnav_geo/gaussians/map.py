"""The incremental Gaussian map: G_t = G_{t-1} united with the frame's predicted Gaussians, de-duplicated in an
Open3D voxel hash, pruned, held under a memory budget; the pillar-grid embedding is updated alongside.

Core object (kiss-icp style): :class:`GaussianMap` with one step method, :meth:`GaussianMap.integrate`.
Per frame:
  1. predict pixel-aligned Gaussians (one per ``stride x stride`` block; untrained: the geometric base, cheap);
  2. group them by voxel (``voxel_size``) and average inside each voxel (moment matching: weighted means of
     position, colour, opacity, features; the spread of positions adds to the scale);
  3. look the voxels up in an ``open3d.core.HashMap`` (voxel -> slot): a hit merges into the stored Gaussian as a
     running weighted average (weights capped at ``max_weight`` so the map keeps adapting), a miss takes a free
     slot;
  4. update the pillar-grid embedding for the new, moved and merged Gaussians;
  5. every ``prune_every`` frames prune by opacity (< ``min_opacity``) and by density (Gaussians observed once,
     not seen again for ``density_min_age`` frames, with fewer than ``density_min_neighbors`` occupied voxels
     among their 26 neighbours: floaters);
  6. if more than ``max_gaussians`` are live, evict the least supported (lowest weight x opacity, then oldest)
     down to ``budget_low_water`` of the budget: memory is bounded for sequences of any length.
Storage is numpy arrays indexed by slot with a free list, so slots (and the hash values) never move.
Merged Gaussians are kept at least ``min_scale_voxels * voxel_size`` wide so that one Gaussian per voxel still
covers the surface.

Gravity alignment for the embedding (``align``): "world" trusts the project's z-up convention (T_align = I);
"auto" estimates gravity from the first frame's surface normals (seeded by the camera's down axis) and keeps
T_align = I when the estimate is within ``align_tolerance_deg`` of world -z; an explicit ``T_align`` always wins.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional, Union

import numpy as np

from iglnav_geo.errors import ConfigError, DataError
from iglnav_geo.gaussians.embedding import PillarGrid, PillarGridConfig, _pack, align_from_gravity, estimate_alignment
from iglnav_geo.gaussians.types import Gaussians


@dataclass
class GaussianMapConfig:
    voxel_size: float = 0.02          # metres: one Gaussian per voxel after de-duplication
    stride: int = 4                   # pixel subsampling (the predictor's block size)
    feature_dim: int = 16             # C, the predictor's feature channels
    max_gaussians: int = 1_000_000    # memory budget (live Gaussians)
    budget_low_water: float = 0.9     # evict down to this fraction of the budget
    max_weight: float = 20.0          # running-average weight cap
    min_opacity: float = 0.05         # prune below
    prune_every: int = 10             # frames between prunes
    density_min_neighbors: int = 2    # of 26 neighbour voxels
    density_min_age: int = 10         # frames since a single observation before it can be pruned as a floater
    min_scale_voxels: float = 0.4     # merged Gaussians are at least this many voxels wide (in-plane std)
    align: str = "auto"               # "auto" | "world" (see module doc)
    align_tolerance_deg: float = 10.0
    weights: Optional[str] = None     # predictor weights: None (geometric base), "default" (shipped) or a path
    torch_threads: int = 1            # set by the runner (process-wide; 0 = leave): small per-frame tensors
    embedding: PillarGridConfig = field(default_factory=PillarGridConfig)

    def validate(self) -> "GaussianMapConfig":
        checks = [("voxel_size", self.voxel_size > 0, "> 0 metres"), ("stride", self.stride >= 1, ">= 1"),
                  ("feature_dim", self.feature_dim >= 0, ">= 0"), ("max_gaussians", self.max_gaussians >= 1, ">= 1"),
                  ("budget_low_water", 0 < self.budget_low_water <= 1, "in (0, 1]"),
                  ("max_weight", self.max_weight >= 1, ">= 1"), ("prune_every", self.prune_every >= 1, ">= 1"),
                  ("align", self.align in ("auto", "world"), "auto or world"),
                  ("embedding.cell_size", self.embedding.cell_size > 0, "> 0 metres"),
                  ("embedding.z_bin", self.embedding.z_bin > 0, "> 0 metres")]
        for name, ok, exp in checks:
            if not ok:
                raise ConfigError(f"map option {name} is {getattr(self, name.split('.')[0])!r}", name, exp)
        return self

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "GaussianMapConfig":
        d = dict(d)
        emb = PillarGridConfig(**d.pop("embedding", {}))
        names = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in names}, embedding=emb)


class GaussianMap:
    """Incremental Gaussian map over an Open3D voxel hash (see the module docstring)."""

    def __init__(self, config: Optional[GaussianMapConfig] = None, T_align: Optional[np.ndarray] = None,
                 predictor=None):
        import open3d as o3d

        self.config = (config or GaussianMapConfig()).validate()
        self._o3d = o3d
        self._predictor = predictor
        self.T_align = None if T_align is None else np.asarray(T_align, np.float64)
        self.grid: Optional[PillarGrid] = None  # made on the first frame (after the predictor fixes C)
        self.align_info: dict = {"method": "given"} if self.T_align is not None else {}
        self._hash = o3d.core.HashMap(1 << 14, o3d.core.int32, (3,), o3d.core.int32, (1,))
        self.sh_k = 1 if predictor is None else predictor.config.sh_k
        self._cap = 0
        self._n = 0                      # slots ever used (high-water mark)
        self._free: list[np.ndarray] = []
        self._alloc_arrays(1 << 14)
        self.frames = 0
        self.stats = {"merged": 0, "inserted": 0, "pruned_opacity": 0, "pruned_density": 0, "evicted": 0}

    # ------------------------------------------------------------------ set-up
    @property
    def predictor(self):
        if self._predictor is None:
            from iglnav_geo.networks.gaussian_predictor import PredictorConfig, load_predictor

            self._predictor = load_predictor(self.config.weights, PredictorConfig(
                stride=self.config.stride, feature_dim=self.config.feature_dim))
            pc = self._predictor.config
            if pc.feature_dim != self.config.feature_dim or pc.stride != self.config.stride:
                # trained weights fix C; the stride may still be chosen per map
                self.config.feature_dim = pc.feature_dim
                pc.stride = self.config.stride
            self.sh_k = pc.sh_k
            self._alloc_arrays(self._cap, force=True)
        return self._predictor

    def _make_grid(self) -> None:
        self.grid = PillarGrid(self.config.feature_dim, self.config.embedding, self.T_align)

    def _layout(self) -> dict:
        """Column slices of the packed float32 state: the linearly averaged block first, then quats, var, weight."""
        k3, c = 3 * self.sh_k, self.config.feature_dim
        o = np.cumsum([0, 3, 1, 3, k3, c, 4, 1, 1])
        names = ("means", "opac", "scales2", "sh", "feat", "quats", "var", "weight")
        return {n: slice(int(o[i]), int(o[i + 1])) for i, n in enumerate(names)}

    def _alloc_arrays(self, cap: int, force: bool = False) -> None:
        lay = self._layout()
        width = lay["weight"].stop
        old = getattr(self, "data", None)
        new = np.zeros((cap, width), np.float32)
        if old is not None and old.shape[1] == width:
            new[:len(old)] = old[:cap]
        self.data = new
        self._lay = lay
        self._lin = slice(0, lay["feat"].stop)  # means, opac, scales2, sh, feat: running weighted means
        for name in ("first_seen", "last_seen", "cell", "active"):
            dt = {"cell": np.int64, "active": bool}.get(name, np.int32)
            o = getattr(self, name, None)
            a = np.zeros(cap, dt)
            if o is not None:
                a[:len(o)] = o[:cap]
            setattr(self, name, a)
        self._cap = cap

    def _col(self, name: str) -> np.ndarray:
        return self.data[:, self._lay[name]]

    means = property(lambda self: self._col("means"))
    scales2 = property(lambda self: self._col("scales2"))
    quats = property(lambda self: self._col("quats"))
    feat = property(lambda self: self._col("feat"))
    opac = property(lambda self: self.data[:, self._lay["opac"].start])
    var = property(lambda self: self.data[:, self._lay["var"].start])
    weight = property(lambda self: self.data[:, self._lay["weight"].start])

    def _take_slots(self, n: int) -> np.ndarray:
        out = []
        while n and self._free:
            f = self._free.pop()
            k = min(n, len(f))
            out.append(f[:k])
            if k < len(f):
                self._free.append(f[k:])
            n -= k
        if n:
            if self._n + n > self._cap:
                self._alloc_arrays(max(self._cap * 2, self._n + n))
            out.append(np.arange(self._n, self._n + n))
            self._n += n
        return np.concatenate(out) if out else np.zeros(0, np.int64)

    def __len__(self) -> int:
        return int(np.count_nonzero(self.active[:self._n]))

    def _ensure_alignment(self, frame, g: Gaussians) -> None:
        if self.grid is not None:
            return
        if self.T_align is not None:
            self._make_grid()
            return
        cfg = self.config
        T_align = np.eye(4)
        self.align_info = {"method": cfg.align}
        if cfg.align == "auto":
            normals = _normals_from_depth(frame, step=max(cfg.stride, 4))
            g_est, frac = estimate_alignment(normals, frame.T_world_cam[:3, 1])
            ang = math.degrees(math.acos(np.clip(-g_est[2], -1, 1)))
            self.align_info.update(gravity_estimate=g_est.tolist(), angle_to_world_down_deg=ang,
                                   horizontal_normal_fraction=frac)
            if ang > cfg.align_tolerance_deg:
                T_align = align_from_gravity(g_est)
        self.T_align = T_align
        self._make_grid()

    # ------------------------------------------------------------------ the step
    def integrate(self, frame) -> dict:
        """Add one posed :class:`~iglnav_geo.data.frame.RGBDFrame`. Returns per-frame counts."""
        if frame.T_world_cam is None:
            raise DataError("frame has no pose", f"frame {frame.index}", "a posed frame (use --poses kiss-icp)")
        pred = self.predictor
        g = pred.predict_frame(frame.rgb, frame.depth, frame.camera.K, frame.T_world_cam)
        self._ensure_alignment(frame, g)
        info = self.insert(g, weights=None)
        self.frames += 1
        if self.frames % self.config.prune_every == 0:
            info.update(self.prune())
        info.update(self.enforce_budget())
        return info

    def insert(self, g: Gaussians, weights: Optional[np.ndarray] = None, var: Optional[np.ndarray] = None) -> dict:
        """Merge a batch of world-frame Gaussians (one frame's, or a loaded map's with their ``weights``)."""
        if self.grid is None:
            self.T_align = np.eye(4) if self.T_align is None else self.T_align
            self._make_grid()
        n = len(g)
        if n == 0:
            return {"new": 0, "merged": 0}
        cfg = self.config
        vs = cfg.voxel_size
        t = self.frames
        lay = self._lay
        means = np.asarray(g.means, np.float64)
        keys = np.floor(means / vs).astype(np.int32)
        code = _pack(keys)
        order = np.argsort(code, kind="stable")
        cs = code[order]
        first = np.r_[True, cs[1:] != cs[:-1]]
        starts = np.flatnonzero(first)
        ukeys = keys[order[starts]]
        q = np.asarray(g.quats, np.float32)
        gid = np.empty(n, np.int64)
        gid[order] = np.cumsum(first) - 1
        q = _align_quats(q, q[order[starts]][gid])  # same disc axis and hemisphere as the voxel's first
        k = self.sh_k
        sh = np.asarray(g.sh, np.float32)[:, :k].reshape(n, -1)
        if sh.shape[1] < 3 * k:
            sh = np.concatenate([sh, np.zeros((n, 3 * k - sh.shape[1]), np.float32)], 1)
        c = cfg.feature_dim
        feat = (np.zeros((n, c), np.float32) if g.features is None or c == 0
                else np.asarray(g.features, np.float32)[:, :c])
        rel = (means - keys * vs).astype(np.float32)  # offsets inside the voxel: small numbers, no cancellation
        sq = (rel * rel).sum(1, keepdims=True)
        if var is not None:
            sq += np.asarray(var, np.float32)[:, None]
        # columns in the packed layout: rel (-> means), opac, scales2, sh, feat, quats, E|rel|^2
        A = np.concatenate([rel, np.asarray(g.opacities, np.float32)[:, None],
                            np.asarray(g.scales, np.float32) ** 2, sh, feat, q, sq], 1)
        w_in = np.ones(n, np.float32) if weights is None else np.asarray(weights, np.float32)
        W = np.bincount(gid, weights=w_in, minlength=len(starts)).astype(np.float32)
        M = _group_sum(gid, len(starts), A, w_in) / W[:, None]
        m_rel = M[:, :3].copy()
        M[:, :3] += ukeys * np.float32(vs)
        m_var = np.maximum(M[:, -1] - (m_rel * m_rel).sum(1), 0.0)  # E|x - mu|^2 inside the voxel
        M = M[:, :-1]  # now exactly the packed layout up to quats
        qs = lay["quats"]
        qm = M[:, qs]
        M[:, qs] = qm / np.maximum(np.sqrt((qm * qm).sum(1, keepdims=True)), 1e-12)
        W = np.minimum(W, cfg.max_weight)

        o3d = self._o3d
        buf, found = self._hash.find(o3d.core.Tensor(ukeys))
        found = found.numpy().astype(bool)
        slots = np.empty(len(ukeys), np.int64)
        if found.any():
            slots[found] = self._hash.value_tensor().numpy()[buf.numpy()[found], 0]
        fs = lay["feat"]
        # ---- merge into existing Gaussians
        f = found
        if f.any():
            s = slots[f]
            old = self.data[s]
            Mf = M[f]
            wa, wb = old[:, lay["weight"].start], W[f]
            tot = wa + wb
            a, b = (wa / tot)[:, None], (wb / tot)[:, None]
            new = np.empty_like(old)
            lin = self._lin
            new[:, lin] = a * old[:, lin] + b * Mf[:, lin]
            d2 = ((old[:, :3] - Mf[:, :3]) ** 2).sum(1)
            new[:, lay["var"].start] = a[:, 0] * old[:, lay["var"].start] + b[:, 0] * m_var[f] + a[:, 0] * b[:, 0] * d2
            qo = old[:, qs]
            qm = a * qo + b * _align_quats(Mf[:, qs], qo)
            new[:, qs] = qm / np.maximum(np.sqrt((qm * qm).sum(1, keepdims=True)), 1e-12)
            new[:, lay["weight"].start] = np.minimum(tot, cfg.max_weight)
            self.data[s] = new
            self.last_seen[s] = t
            # embedding: moved Gaussians change cell, the rest update in place
            cell = self.cell[s]
            if c:  # every merged Gaussian's feature changes in its cell ...
                self.grid.update(cell, old[:, fs], new[:, fs])
            moved = np.any(self.grid.voxel_index(new[:, :3]) != self.grid.keys[cell], axis=1)
            if moved.any():  # ... and the few whose mean crossed a cell boundary move
                new_cells = self.grid.cells_of(new[moved, :3])
                self.grid.add(cell[moved], new[moved, fs] if c else None, -1)
                self.grid.add(new_cells, new[moved, fs] if c else None, +1)
                self.cell[s[moved]] = new_cells
        # ---- new Gaussians
        nf = ~found
        n_new = int(nf.sum())
        if n_new:
            s = self._take_slots(n_new)
            slots[nf] = s
            self._hash.insert(o3d.core.Tensor(ukeys[nf]), o3d.core.Tensor(s.astype(np.int32)[:, None]))
            row = np.empty((n_new, self.data.shape[1]), np.float32)
            row[:, :qs.stop] = M[nf]
            row[:, lay["var"].start] = m_var[nf]
            row[:, lay["weight"].start] = W[nf]
            self.data[s] = row
            self.first_seen[s] = t
            self.last_seen[s] = t
            self.active[s] = True
            self.cell[s] = cells = self.grid.cells_of(row[:, :3])
            self.grid.add(cells, row[:, fs] if c else None, +1)
        n_m = int(found.sum())
        self.stats["merged"] += n_m
        self.stats["inserted"] += n_new
        return {"new": n_new, "merged": n_m}

    # ------------------------------------------------------------------ pruning and budget
    def remove(self, slots: np.ndarray) -> None:
        """Delete Gaussians by slot: hash entries, embedding contributions, slot to the free list."""
        slots = np.asarray(slots, np.int64)
        slots = slots[self.active[slots]]
        if len(slots) == 0:
            return
        keys = np.floor(self.means[slots].astype(np.float64) / self.config.voxel_size).astype(np.int32)
        self._hash.erase(self._o3d.core.Tensor(keys))
        self.grid.add(self.cell[slots], self.feat[slots] if self.config.feature_dim else None, -1)
        self.active[slots] = False
        self._free.append(slots)

    def prune(self) -> dict:
        cfg = self.config
        live = np.flatnonzero(self.active[:self._n])
        low = live[self.opac[live] < cfg.min_opacity]
        self.remove(low)
        live = np.flatnonzero(self.active[:self._n])
        cand = live[(self.weight[live] <= 1.0) & (self.last_seen[live] <= self.frames - 1 - cfg.density_min_age)]
        dens = np.zeros(0, np.int64)
        if len(cand):
            keys = np.floor(self.means[cand].astype(np.float64) / cfg.voxel_size).astype(np.int32)
            offs = np.array([(i, j, l) for i in (-1, 0, 1) for j in (-1, 0, 1) for l in (-1, 0, 1)
                             if (i, j, l) != (0, 0, 0)], np.int32)
            nb = (keys[:, None, :] + offs[None]).reshape(-1, 3)
            _, hit = self._hash.find(self._o3d.core.Tensor(nb))
            cnt = hit.numpy().astype(bool).reshape(len(cand), 26).sum(1)
            dens = cand[cnt < cfg.density_min_neighbors]
            self.remove(dens)
        self.stats["pruned_opacity"] += len(low)
        self.stats["pruned_density"] += len(dens)
        return {"pruned_opacity": int(len(low)), "pruned_density": int(len(dens))}

    def enforce_budget(self) -> dict:
        cfg = self.config
        n = len(self)
        if n <= cfg.max_gaussians:
            return {}
        target = max(1, int(cfg.max_gaussians * cfg.budget_low_water))
        live = np.flatnonzero(self.active[:self._n])
        # least support first; among equals the longest unseen
        score = (self.weight[live].astype(np.float64) * self.opac[live]
                 + 1e-6 * (self.last_seen[live] / (self.frames + 1)))
        drop = live[np.argpartition(score, n - target - 1)[:n - target]]
        self.remove(drop)
        self.stats["evicted"] += len(drop)
        return {"evicted": int(len(drop))}

    # ------------------------------------------------------------------ export
    def effective_scales(self, slots: np.ndarray) -> np.ndarray:
        """Stored scales widened by the in-voxel spread of the merged positions, in the disc plane (local x, y:
        the spread lies along the surface); local z, the disc normal, keeps its own scale."""
        s2 = self.scales2[slots].astype(np.float64)
        s2[:, :2] += (self.var[slots] / 2.0)[:, None]
        s = np.sqrt(s2)
        s[:, :2] = np.maximum(s[:, :2], self.config.min_scale_voxels * self.config.voxel_size)
        return s.astype(np.float32)

    def gaussians(self) -> Gaussians:
        """The live map as numpy :class:`Gaussians` (features included when C > 0)."""
        s = np.flatnonzero(self.active[:self._n])
        sh = self.data[s, self._lay["sh"]].reshape(len(s), self.sh_k, 3)
        return Gaussians(self.means[s].copy(), self.quats[s].copy(), self.effective_scales(s), self.opac[s].copy(),
                         sh, self.feat[s].copy() if self.config.feature_dim else None)

    def embedding(self) -> dict:
        """Dense pillar grid (see :meth:`PillarGrid.dense`)."""
        if self.grid is None:
            self.T_align = np.eye(4) if self.T_align is None else self.T_align
            self._make_grid()
        return self.grid.dense()

    def save(self, out_dir: Union[str, Path]) -> dict:
        """Write ``map.ply`` (standard 3DGS + feat_*), ``embedding.npz`` and ``map_state.npz`` (weights and
        config, to continue mapping). Returns the paths."""
        from iglnav_geo.gaussians.ply import save_ply
        from iglnav_geo.io_utils import atomic_path

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        save_ply(out / "map.ply", self.gaussians())
        self.embedding()
        self.grid.save(out / "embedding.npz")
        s = np.flatnonzero(self.active[:self._n])
        with atomic_path(out / "map_state.npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, weight=self.weight[s], var=self.var[s], scales2=self.scales2[s],
                                    last_seen=self.last_seen[s], first_seen=self.first_seen[s],
                                    T_align=self.T_align, frames=self.frames,
                                    config=json.dumps(self.config.to_dict()))
        return {"map": out / "map.ply", "embedding": out / "embedding.npz", "state": out / "map_state.npz"}

    @classmethod
    def load(cls, map_dir: Union[str, Path], config: Optional[GaussianMapConfig] = None,
             predictor=None) -> "GaussianMap":
        """A saved map (``map.ply`` + optional ``map_state.npz``), or any 3DGS PLY, ready to continue mapping.
        Without a state file every Gaussian counts as one observation and T_align is the identity."""
        from iglnav_geo.gaussians.ply import load_ply

        p = Path(map_dir)
        ply = p if p.suffix == ".ply" else p / "map.ply"
        g = load_ply(ply)
        state_path = ply.parent / "map_state.npz"
        state = None
        if state_path.is_file():
            with np.load(state_path) as z:
                state = {k: z[k] for k in z.files}
            if len(state["weight"]) != len(g):
                raise DataError(f"map_state.npz holds {len(state['weight'])} Gaussians, map.ply {len(g)}",
                                str(state_path), "the state saved with the same map")
        if config is None:
            config = (GaussianMapConfig.from_dict(json.loads(str(state["config"]))) if state is not None
                      else GaussianMapConfig(feature_dim=0 if g.features is None else g.features.shape[1]))
        if g.features is not None:
            config.feature_dim = g.features.shape[1]
        m = cls(config, T_align=None if state is None else state["T_align"], predictor=predictor)
        m.sh_k = g.sh.shape[1] if predictor is None else predictor.config.sh_k
        m._alloc_arrays(max(1 << 14, 2 * len(g)), force=True)
        if state is not None:
            g.scales = np.sqrt(state["scales2"]).astype(np.float32)
        m.insert(g, weights=None if state is None else state["weight"],
                 var=None if state is None else state["var"])
        if state is not None:
            m.frames = int(state["frames"])
        return m


def _group_sum(gid: np.ndarray, n_groups: int, A: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``(n_groups, D)`` sums of the rows of ``A`` ``(N, D)`` weighted by ``w`` ``(N,)`` per group ``gid``
    (one sparse matrix product: several times faster than ``np.add.reduceat`` along rows)."""
    import scipy.sparse as sp

    S = sp.csr_matrix((w, (gid, np.arange(len(gid)))), shape=(n_groups, len(gid)))
    return np.asarray(S @ A)


def _disc_axis(q: np.ndarray) -> np.ndarray:
    """Local z axis (the disc normal) of wxyz quaternions ``(N, 4)`` in world coordinates."""
    w, x, y, z = q.T
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], 1)


def _align_quats(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``q`` made averageable with ``ref`` (both ``(N, 4)``): a disc is the same with its axis reversed, so where
    the axes disagree turn q by 180 deg about its local x (z -> -z); then pick the quaternion sign nearer ref."""
    flip = (_disc_axis(q) * _disc_axis(ref)).sum(1) < 0
    if flip.any():
        w, x, y, z = q[flip].T
        q = q.copy()
        q[flip] = np.stack([-x, w, z, -y], 1)  # q * (0, 1, 0, 0)
    return q * np.where((q * ref).sum(1) < 0, -1.0, 1.0)[:, None]


def _normals_from_depth(frame, step: int = 4) -> np.ndarray:
    """World-frame unit normals ``(N, 3)`` from the subsampled depth image (cross products of neighbours)."""
    d = frame.depth[::step, ::step].astype(np.float64)
    cam = frame.camera
    v, u = np.mgrid[0:d.shape[0], 0:d.shape[1]] * step
    P = np.stack([(u - cam.cx) / cam.fx * d, (v - cam.cy) / cam.fy * d, d], -1)
    dx = P[1:-1, 2:] - P[1:-1, :-2]
    dy = P[2:, 1:-1] - P[:-2, 1:-1]
    n = np.cross(dx, dy)
    ok = (d[1:-1, 2:] > 0) & (d[1:-1, :-2] > 0) & (d[2:, 1:-1] > 0) & (d[:-2, 1:-1] > 0)
    dd = d[1:-1, 1:-1]
    # reject depth discontinuities: neighbours within 5 % of the centre depth
    ok &= (np.abs(d[1:-1, 2:] - d[1:-1, :-2]) < 0.1 * dd) & (np.abs(d[2:, 1:-1] - d[:-2, 1:-1]) < 0.1 * dd)
    n = n[ok]
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return n @ frame.T_world_cam[:3, :3].T

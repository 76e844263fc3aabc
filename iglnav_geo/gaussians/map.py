"""The incremental Gaussian map: G_t = G_{t-1} united with the frame's predicted Gaussians, de-duplicated in a
voxel hash, pruned, held under a memory budget; the pillar-grid embedding is updated alongside.

Core object (kiss-icp style): :class:`GaussianMap` with one step method, :meth:`GaussianMap.integrate`.
Per frame:
  1. predict pixel-aligned Gaussians (one per ``stride x stride`` block; untrained: the geometric base, cheap);
  2. group them by voxel (``voxel_size``) and average inside each voxel (moment matching: weighted means of
     position, colour, opacity, features; the spread of positions adds to the scale);
  3. look the voxels up in the voxel hash (:class:`~iglnav_geo.gaussians.voxel_hash.VoxelHash`, voxel -> slot):
     a hit merges into the stored Gaussian as a running weighted average (weights capped at ``max_weight`` so the
     map keeps adapting), a miss takes a free slot;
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple, Optional, Union

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.errors import ConfigError, DataError, Hint, PoseError
from iglnav_geo.gaussians.embedding import (PillarGrid, PillarGridConfig, align_from_gravity, estimate_alignment,
                                            pack_voxel_keys)
from iglnav_geo.gaussians.types import Gaussians


@dataclass
class GaussianMapConfig(ConfigBase):
    """The incremental map's settings (the stages of the module docstring)."""

    voxel_size: float = 0.02          # edge of a map voxel (one Gaussian per voxel after de-duplication), metres
    stride: int = 4                   # one predicted Gaussian per stride x stride pixel block (pixels)
    feature_dim: int = 16             # C, feature channels per Gaussian (the embedding's channels)
    max_gaussians: int = 1_000_000    # memory budget: live Gaussians, at most
    budget_low_water: float = 0.9     # over budget, evict down to this fraction of it
    max_weight: float = 20.0          # cap of a Gaussian's running-average weight (observations)
    min_opacity: float = 0.05         # prune Gaussians below this opacity
    prune_every: int = 10             # frames between prunes
    density_min_neighbors: int = 2    # a once-seen Gaussian with fewer occupied voxels of its 26 neighbours is a
    #                                   floater
    density_min_age: int = 10         # ... pruned once not seen again for this many frames
    min_scale_voxels: float = 0.4     # merged Gaussians are at least this many voxels wide (in-plane std)
    align: str = "auto"               # gravity for the embedding: "auto" (estimated) or "world" (z-up trusted)
    align_tolerance_deg: float = 10.0  # "auto": an estimate within this of world -z keeps T_align = I, degrees
    weights: Optional[str] = None     # predictor weights: None (geometric base), "default" (shipped) or a path
    torch_threads: int = 1            # torch CPU threads, process-wide, set by the runner (0: leave as is)
    embedding: PillarGridConfig = field(default_factory=PillarGridConfig)  # the scene embedding's grid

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


class GaussianMap:
    """Incremental Gaussian map over a voxel hash (see the module docstring)."""

    def __init__(self, config: Optional[GaussianMapConfig] = None, T_align: Optional[np.ndarray] = None,
                 predictor=None):
        import open3d as o3d

        from iglnav_geo.gaussians.voxel_hash import VoxelHash

        self.config = (config or GaussianMapConfig()).validate()
        self._o3d = o3d
        self._predictor = predictor
        self.T_align = None if T_align is None else np.asarray(T_align, np.float64)
        self.grid: Optional[PillarGrid] = None  # made on the first frame (after the predictor fixes C)
        self.align_info: dict = {"method": "given"} if self.T_align is not None else {}
        self._hash = VoxelHash(1 << 14)  # voxel key -> slot
        self.sh_k = 1 if predictor is None else predictor.config.sh_k
        self._cap = 0
        self._n = 0                      # slots ever used (high-water mark)
        self._free: list[np.ndarray] = []
        self._removed: list[np.ndarray] = []  # voxel keys removed since the last prune (see :meth:`prune`)
        self._n_removed = 0
        self._version = 0                # bumped by every change to the exported columns (see :meth:`gaussians`)
        self._export: Optional[tuple] = None  # (version, Gaussians) of the last export
        self._alloc_arrays(1 << 14)
        self.frames = 0
        self.stats = {"merged": 0, "inserted": 0, "pruned_opacity": 0, "pruned_density": 0, "evicted": 0}

    # ------------------------------------------------------------------ set-up
    @property
    def predictor(self):
        """The frame predictor (None until the first :meth:`integrate` loads it, unless one was given)."""
        return self._predictor

    def load_predictor(self):
        """Load the predictor the config names, once, and return it. Trained weights fix C (the config follows
        them) and the SH degree; the stride may still be chosen per map. Only an empty map may change its storage
        layout."""
        if self._predictor is not None:
            return self._predictor
        from iglnav_geo.networks.gaussian_predictor import PredictorConfig, load_predictor

        pred = load_predictor(self.config.weights, PredictorConfig(stride=self.config.stride,
                                                                   feature_dim=self.config.feature_dim))
        pred.config.stride = self.config.stride
        if (pred.config.feature_dim, pred.config.sh_k) != (self.config.feature_dim, self.sh_k):
            if self._n:
                raise ConfigError(f"the predictor's weights give {pred.config.feature_dim} feature channels and "
                                  f"{pred.config.sh_k} SH coefficients, the map holds {self.config.feature_dim} and "
                                  f"{self.sh_k}", f"weights {self.config.weights!r}",
                                  "weights that match the map being continued")
            self.config.feature_dim = pred.config.feature_dim
            self.sh_k = pred.config.sh_k
            self._alloc_arrays(self._cap)
        self._predictor = pred
        return pred

    def _make_grid(self) -> None:
        self.grid = PillarGrid(self.config.feature_dim, self.config.embedding, self.T_align)

    def _layout(self) -> dict:
        """Column slices of the packed float32 state: the linearly averaged block first, then quats, var, weight."""
        k3, c = 3 * self.sh_k, self.config.feature_dim
        o = np.cumsum([0, 3, 1, 3, k3, c, 4, 1, 1])
        names = ("means", "opac", "scales2", "sh", "feat", "quats", "var", "weight")
        return {n: slice(int(o[i]), int(o[i + 1])) for i, n in enumerate(names)}

    def _alloc_arrays(self, cap: int) -> None:
        """(Re)allocate the per-slot storage for ``cap`` slots, keeping the first ``cap`` rows. The packed layout
        follows ``sh_k`` and ``feature_dim``; when they changed, the old rows cannot be kept: the map must be empty."""
        lay = self._layout()
        width = lay["weight"].stop
        old = getattr(self, "data", None)
        if old is not None and old.shape[1] != width and self._n:
            raise ConfigError(f"storage layout change ({old.shape[1]} -> {width} columns) on a map of {self._n} slots",
                              "GaussianMap storage", "a layout change only before the first Gaussian")
        new = np.zeros((cap, width), np.float32)
        if old is not None and old.shape[1] == width:
            new[:len(old)] = old[:cap]
        self.data = new
        self._lay = lay
        self._lin = slice(0, lay["feat"].stop)  # means, opac, scales2, sh, feat: running weighted means
        for name, dt, shape in (("first_seen", np.int32, ()), ("last_seen", np.int32, ()), ("cell", np.int64, ()),
                                ("active", bool, ()), ("voxel_key", np.int32, (3,)), ("_dens_ok", bool, ())):
            o = getattr(self, name, None)
            a = np.zeros((cap,) + shape, dt)
            if o is not None:
                a[:len(o)] = o[:cap]
            setattr(self, name, a)
        self._cap = cap
        self._changed()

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
            raise DataError("frame has no pose", f"frame {frame.index}", "a posed frame",
                            hint=Hint("poses", "kiss-icp"))
        self.load_predictor()
        g = Gaussians(**self._predictor.predict_frame(frame.rgb, frame.depth, frame.camera.K, frame.T_world_cam))
        self._ensure_alignment(frame, g)
        info = self.insert(g, weights=None)
        self.frames += 1
        if self.frames % self.config.prune_every == 0:
            info.update(self.prune())
        info.update(self.enforce_budget())
        return info

    def insert(self, g: Gaussians, weights: Optional[np.ndarray] = None, var: Optional[np.ndarray] = None) -> dict:
        """Merge a batch of world-frame Gaussians (one frame's, or a loaded map's with their ``weights`` and in-voxel
        position variances ``var``): average them per voxel, merge the voxels the hash knows, allocate the rest."""
        if self.grid is None:
            self.T_align = np.eye(4) if self.T_align is None else self.T_align
            self._make_grid()
        if len(g) == 0:
            return {"new": 0, "merged": 0}
        voxels = self._associate(g, weights, var)
        held = self._hash.lookup(voxels.keys)
        found = held >= 0
        if found.any():
            self._merge(held[found], voxels.subset(found))
        n_new = int(np.count_nonzero(~found))
        if n_new:
            self._allocate(voxels.subset(~found))
        n_merged = int(found.sum())
        self.stats["merged"] += n_merged
        self.stats["inserted"] += n_new
        return {"new": n_new, "merged": n_merged}

    def _associate(self, g: Gaussians, weights: Optional[np.ndarray], var: Optional[np.ndarray]) -> "_VoxelAverages":
        """Group the batch by voxel and average inside each voxel (moment matching, in the packed layout)."""
        cfg = self.config
        n, vs, k, c = len(g), cfg.voxel_size, self.sh_k, cfg.feature_dim
        means = np.asarray(g.means, np.float64)
        keys = np.floor(means / vs).astype(np.int32)
        code = pack_voxel_keys(keys)
        order = np.argsort(code, kind="stable")
        sorted_code = code[order]
        first = np.r_[True, sorted_code[1:] != sorted_code[:-1]]
        starts = np.flatnonzero(first)
        voxel_keys = keys[order[starts]]
        group = np.empty(n, np.int64)
        group[order] = np.cumsum(first) - 1
        quats = np.asarray(g.quats, np.float32)
        quats = _align_quats(quats, quats[order[starts]][group])  # same disc axis and hemisphere as the voxel's first
        sh = np.asarray(g.sh, np.float32)[:, :k].reshape(n, -1)
        if sh.shape[1] < 3 * k:
            sh = np.concatenate([sh, np.zeros((n, 3 * k - sh.shape[1]), np.float32)], 1)
        feat = (np.zeros((n, c), np.float32) if g.features is None or c == 0
                else np.asarray(g.features, np.float32)[:, :c])
        rel = (means - keys * vs).astype(np.float32)  # offsets inside the voxel: small numbers, no cancellation
        sq = (rel * rel).sum(1, keepdims=True)
        if var is not None:
            sq += np.asarray(var, np.float32)[:, None]
        # columns in the packed layout: rel (-> means), opac, scales2, sh, feat, quats, then E|rel|^2
        A = np.concatenate([rel, np.asarray(g.opacities, np.float32)[:, None],
                            np.asarray(g.scales, np.float32) ** 2, sh, feat, quats, sq], 1)
        w_in = np.ones(n, np.float32) if weights is None else np.asarray(weights, np.float32)
        W = np.bincount(group, weights=w_in, minlength=len(starts)).astype(np.float32)
        rows = _group_sum(group, len(starts), A, w_in) / W[:, None]
        mean_rel = rows[:, :3].copy()
        rows[:, :3] += voxel_keys * np.float32(vs)
        in_voxel_var = np.maximum(rows[:, -1] - (mean_rel * mean_rel).sum(1), 0.0)  # E|x - mu|^2 in the voxel
        rows = rows[:, :-1]  # now exactly the packed layout up to quats
        rows[:, self._lay["quats"]] = _normalised(rows[:, self._lay["quats"]])
        return _VoxelAverages(voxel_keys, rows, in_voxel_var, np.minimum(W, cfg.max_weight))

    def _merge(self, slots: np.ndarray, voxels: "_VoxelAverages") -> None:
        """Running weighted average of the stored Gaussians at ``slots`` with the batch's voxel averages."""
        lay, qs, lin = self._lay, self._lay["quats"], self._lin
        iw, iv = lay["weight"].start, lay["var"].start
        self._changed()
        old = self.data[slots]
        w_old, w_new = old[:, iw], voxels.weight
        total = w_old + w_new
        a, b = (w_old / total)[:, None], (w_new / total)[:, None]
        new = np.empty_like(old)
        new[:, lin] = a * old[:, lin] + b * voxels.rows[:, lin]
        d2 = ((old[:, :3] - voxels.rows[:, :3]) ** 2).sum(1)
        new[:, iv] = a[:, 0] * old[:, iv] + b[:, 0] * voxels.var + a[:, 0] * b[:, 0] * d2
        q_old = old[:, qs]
        new[:, qs] = _normalised(a * q_old + b * _align_quats(voxels.rows[:, qs], q_old))
        new[:, iw] = np.minimum(total, self.config.max_weight)
        self.data[slots] = new
        self.last_seen[slots] = self.frames
        self._update_embedding(slots, old, new)

    def _update_embedding(self, slots: np.ndarray, old: np.ndarray, new: np.ndarray) -> None:
        """Merged Gaussians: every feature changes in its cell, and the few whose mean crossed a cell boundary move."""
        fs = self._lay["feat"]
        has_feat = self.config.feature_dim > 0
        cell = self.cell[slots]
        if has_feat:
            self.grid.update(cell, old[:, fs], new[:, fs])
        moved = np.any(self.grid.voxel_index(new[:, :3]) != self.grid.keys[cell], axis=1)
        if moved.any():
            new_cells = self.grid.cells_of(new[moved, :3])
            self.grid.add(cell[moved], new[moved, fs] if has_feat else None, -1)
            self.grid.add(new_cells, new[moved, fs] if has_feat else None, +1)
            self.cell[slots[moved]] = new_cells

    def _allocate(self, voxels: "_VoxelAverages") -> None:
        """New Gaussians for voxels the hash does not know: free slots, hash entries, the voxel key per slot (what
        :meth:`remove` erases), and their embedding contributions."""
        self._changed()
        lay = self._lay
        slots = self._take_slots(len(voxels.keys))
        self._hash.insert(voxels.keys, slots)
        row = np.empty((len(slots), self.data.shape[1]), np.float32)
        row[:, :lay["quats"].stop] = voxels.rows
        row[:, lay["var"].start] = voxels.var
        row[:, lay["weight"].start] = voxels.weight
        self.data[slots] = row
        self.voxel_key[slots] = voxels.keys
        self.first_seen[slots] = self.frames
        self.last_seen[slots] = self.frames
        self.active[slots] = True
        self._dens_ok[slots] = False  # a new voxel: its neighbours are counted at its first density check
        self.cell[slots] = cells = self.grid.cells_of(row[:, :3])
        self.grid.add(cells, row[:, lay["feat"]] if self.config.feature_dim else None, +1)

    # ------------------------------------------------------------------ pruning and budget
    def remove(self, slots: np.ndarray) -> None:
        """Delete Gaussians by slot: hash entries, embedding contributions, slot to the free list."""
        slots = np.asarray(slots, np.int64)
        slots = slots[self.active[slots]]
        if len(slots) == 0:
            return
        self._changed()
        self._hash.erase(self.voxel_key[slots])   # the keys they were inserted under
        self._removed.append(self.voxel_key[slots].copy())  # their neighbours' density counts dropped
        self._n_removed += len(slots)
        if self._n_removed > max(self._n, 1024):  # bounded memory between prunes: recount every candidate
            self._dens_ok[:] = False
            self._removed, self._n_removed = [], 0
        self.grid.add(self.cell[slots], self.feat[slots] if self.config.feature_dim else None, -1)
        self.active[slots] = False
        self._free.append(slots)

    def prune(self) -> dict:
        """Remove Gaussians below ``min_opacity``, then floaters: Gaussians observed once (weight <= 1), unseen for
        ``density_min_age`` frames, with fewer than ``density_min_neighbors`` occupied voxels among their 26
        neighbours.

        The neighbour count of a voxel only drops when a neighbouring voxel is removed, so a candidate that had
        enough neighbours at an earlier prune keeps them until a voxel next to it goes (``_dens_ok``); only new
        candidates and those next to a voxel removed since are counted again, faces first, then edges, then
        corners, stopping at ``density_min_neighbors``. The result is the same as counting every candidate's 26
        neighbours at every prune; the cost follows the change since the last prune, not the map's size."""
        cfg = self.config
        live = np.flatnonzero(self.active[:self._n])
        is_low = self.opac[live] < cfg.min_opacity
        low = live[is_low]
        self.remove(low)
        live = live[~is_low]
        cand = live[(self.weight[live] <= 1.0) & (self.last_seen[live] <= self.frames - 1 - cfg.density_min_age)]
        self._invalidate_density(len(cand))
        dens = np.zeros(0, np.int64)
        todo = cand[~self._dens_ok[cand]]
        if len(todo):
            cnt = self._neighbour_counts(self.voxel_key[todo], cfg.density_min_neighbors)
            ok = cnt >= cfg.density_min_neighbors
            self._dens_ok[todo[ok]] = True
            dens = todo[~ok]
            self.remove(dens)
        self.stats["pruned_opacity"] += len(low)
        self.stats["pruned_density"] += len(dens)
        return {"pruned_opacity": int(len(low)), "pruned_density": int(len(dens))}

    def _invalidate_density(self, n_cand: int) -> None:
        """Forget the density checks of the voxels next to those removed since the last prune (all of them when
        more voxels were removed than there are candidates: counting those again is cheaper)."""
        if not self._removed:
            return
        keys = np.concatenate(self._removed)
        self._removed, self._n_removed = [], 0
        if len(keys) > max(n_cand, 1024):
            self._dens_ok[:] = False
            return
        _, first = np.unique(pack_voxel_keys(keys), return_index=True)
        nb = (keys[first][:, None, :] + _NEIGHBOURS[None]).reshape(-1, 3)
        held = self._hash.lookup(nb)
        self._dens_ok[held[held >= 0]] = False

    def _neighbour_counts(self, keys: np.ndarray, need: int) -> np.ndarray:
        """Occupied voxels among the 26 neighbours of each voxel ``keys`` ``(N, 3)``, counted up to ``need``: a
        returned count ``>= need`` may be lower than the full count (the remaining neighbours are not looked up)."""
        cnt = np.zeros(len(keys), np.int64)
        idx = np.arange(len(keys))
        for offs in _NEIGHBOUR_STAGES:
            if len(idx) == 0:
                break
            nb = (keys[idx][:, None, :] + offs[None]).reshape(-1, 3)
            hit = self._hash.lookup(nb) >= 0
            cnt[idx] += hit.reshape(len(idx), len(offs)).sum(1)
            idx = idx[cnt[idx] < need]
        return cnt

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

    # ------------------------------------------------------------------ re-anchoring (SLAM pose graph corrections)
    @property
    def slot_count(self) -> int:
        """Slot ids are ``0 .. slot_count - 1`` (live or free): the size for per-slot side tables."""
        return self._n

    def live_slots(self, first_seen: Optional[int] = None) -> np.ndarray:
        """Slots of the live Gaussians; with ``first_seen``, only those created by that integration (0-based
        frame count; the last one is ``frames - 1``)."""
        live = np.flatnonzero(self.active[:self._n])
        return live if first_seen is None else live[self.first_seen[live] == first_seen]

    def transform_slots(self, slots: np.ndarray, T: np.ndarray) -> np.ndarray:
        """Move the Gaussians in ``slots`` by the rigid world transforms ``T`` (``(N, 4, 4)``, one per slot, or one
        ``(4, 4)`` for all): means and rotations move; shape, colour, features, weight and age stay; the voxel hash
        and the embedding follow (remove, then insert: Gaussians that land in a voxel already held merge with it,
        keeping the older first and the newer last sighting). Returns, per input slot, the slot it is in afterwards
        (merged ones share one; -1 for a slot that was not live)."""
        from iglnav_geo.geometry.se3 import rot_to_quat

        slots = np.asarray(slots, np.int64)
        out = np.full(len(slots), -1, np.int64)
        live = self.active[slots] if len(slots) else np.zeros(0, bool)
        s = slots[live]
        if len(s) == 0:
            return out
        D = np.asarray(T, np.float64)
        D = np.broadcast_to(D, (len(s), 4, 4)) if D.ndim == 2 else D[live]
        means = np.einsum("nij,nj->ni", D[:, :3, :3], self.means[s].astype(np.float64)) + D[:, :3, 3]
        qd = rot_to_quat(D[:, :3, :3])  # xyzw
        aw, ax, ay, az = qd[:, 3], qd[:, 0], qd[:, 1], qd[:, 2]
        bw, bx, by, bz = self.quats[s].astype(np.float64).T
        quats = np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                          aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], 1)
        sh = self.data[s, self._lay["sh"]].reshape(len(s), self.sh_k, 3).copy()
        feat = self.feat[s].copy() if self.config.feature_dim else None
        moved = Gaussians(means, quats.astype(np.float32), np.sqrt(self.scales2[s]).astype(np.float32),
                          self.opac[s].copy(), sh, feat)
        weight, var = self.weight[s].copy(), self.var[s].copy()
        first, last = self.first_seen[s].copy(), self.last_seen[s].copy()
        self.remove(s)
        keys = np.floor(means / self.config.voxel_size).astype(np.int32)

        def held():
            return self._hash.lookup(keys)

        pre = held()  # voxels another (unmoved) Gaussian already holds
        has = pre >= 0
        first[has] = np.minimum(first[has], self.first_seen[pre[has]])
        last[has] = np.maximum(last[has], self.last_seen[pre[has]])
        self.insert(moved, weights=weight, var=var)
        now = held()
        ok = now >= 0
        self.first_seen[now[ok]] = np.iinfo(np.int32).max
        self.last_seen[now[ok]] = -1
        np.minimum.at(self.first_seen, now[ok], first[ok])
        np.maximum.at(self.last_seen, now[ok], last[ok])
        out[np.flatnonzero(live)] = now
        return out

    # ------------------------------------------------------------------ appearance
    def set_appearance(self, slots: np.ndarray, rgb: Optional[np.ndarray] = None,
                       opacities: Optional[np.ndarray] = None) -> None:
        """Overwrite the colour (``rgb`` ``(N, 3)`` in [0, 1], as the SH DC term; higher SH bands zeroed) and/or
        the opacity ``(N,)`` of the Gaussians at ``slots`` (e.g. after a photometric polish). Geometry, weights and
        the embedding are untouched; later frames keep averaging into these values."""
        from iglnav_geo.geometry.sh import SH_C0

        slots = np.asarray(slots, np.int64)
        self._changed()
        if rgb is not None:
            sh = np.zeros((len(slots), 3 * self.sh_k), np.float32)
            sh[:, :3] = (np.asarray(rgb, np.float32) - 0.5) / SH_C0
            self.data[slots, self._lay["sh"]] = sh
        if opacities is not None:
            self.data[slots, self._lay["opac"].start] = np.asarray(opacities, np.float32)

    # ------------------------------------------------------------------ export
    def effective_scales(self, slots: np.ndarray) -> np.ndarray:
        """Stored scales widened by the in-voxel spread of the merged positions, in the disc plane (local x, y:
        the spread lies along the surface); local z, the disc normal, keeps its own scale."""
        s2 = self.scales2[slots].astype(np.float64)
        s2[:, :2] += (self.var[slots] / 2.0)[:, None]
        s = np.sqrt(s2)
        s[:, :2] = np.maximum(s[:, :2], self.config.min_scale_voxels * self.config.voxel_size)
        return s.astype(np.float32)

    def _changed(self) -> None:
        """Every write to the exported columns or the live set calls this: the cached export is stale."""
        self._version += 1
        self._export = None

    @property
    def version(self) -> int:
        """A counter that changes whenever the live map does (integrate, insert, prune, remove, re-anchor,
        appearance): a key for caches of anything derived from :meth:`gaussians`."""
        return self._version

    def gaussians(self) -> Gaussians:
        """The live map as numpy :class:`Gaussians` (features included when C > 0). The export is cached until the
        map changes (:attr:`version`): repeated calls between integrations return the same arrays (a copy of the
        map's storage, shared between those callers; treat them as read-only)."""
        if self._export is not None and self._export[0] == self._version:
            return self._export[1]
        s = self.live_slots()
        sh = self.data[s, self._lay["sh"]].reshape(len(s), self.sh_k, 3)
        g = Gaussians(self.means[s].copy(), self.quats[s].copy(), self.effective_scales(s), self.opac[s].copy(),
                      sh, self.feat[s].copy() if self.config.feature_dim else None)
        self._export = (self._version, g)
        return g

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
        m._alloc_arrays(max(1 << 14, 2 * len(g)))
        if state is not None:
            g.scales = np.sqrt(state["scales2"]).astype(np.float32)
        m.insert(g, weights=None if state is None else state["weight"],
                 var=None if state is None else state["var"])
        if state is not None:
            m.frames = int(state["frames"])
        return m


_NEIGHBOUR_STAGES = tuple(np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                                   if abs(i) + abs(j) + abs(k) == d], np.int32) for d in (1, 2, 3))  # 6, 12, 8
_NEIGHBOURS = np.concatenate(_NEIGHBOUR_STAGES)


def _group_sum(gid: np.ndarray, n_groups: int, A: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``(n_groups, D)`` sums of the rows of ``A`` ``(N, D)`` weighted by ``w`` ``(N,)`` per group ``gid``
    (one sparse matrix product: several times faster than ``np.add.reduceat`` along rows)."""
    import scipy.sparse as sp

    S = sp.csr_matrix((w, (gid, np.arange(len(gid)))), shape=(n_groups, len(gid)))
    return np.asarray(S @ A)


class _VoxelAverages(NamedTuple):
    """A batch averaged per voxel (U voxels): integer voxel keys (U, 3), packed rows up to the quaternions
    (U, layout["quats"].stop), in-voxel position variance (U,), capped weight (U,)."""
    keys: np.ndarray
    rows: np.ndarray
    var: np.ndarray
    weight: np.ndarray

    def subset(self, mask: np.ndarray) -> "_VoxelAverages":
        return _VoxelAverages(*(a[mask] for a in self))


def _normalised(q: np.ndarray) -> np.ndarray:
    return q / np.maximum(np.sqrt((q * q).sum(1, keepdims=True)), 1e-12)


def _disc_axis(quat_wxyz: np.ndarray) -> np.ndarray:
    """Local z axis (the disc normal) of quaternions ``(N, 4)`` in world coordinates: the third column of
    :func:`~iglnav_geo.geometry.se3.quat_wxyz_to_rot`, the same expressions without the other six entries."""
    q = np.asarray(quat_wxyz, dtype=np.float64)[:, [1, 2, 3, 0]]  # xyzw, normalised in quat_to_rot's order
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-12) or not np.all(np.isfinite(q)):
        raise PoseError("quaternion has zero norm or is not finite", "quat_to_rot", "a unit quaternion")
    x, y, z, w = (q / n).T
    return np.stack([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)], 1)


def _align_quats(q: np.ndarray, ref: np.ndarray) -> np.ndarray:  # both quat_wxyz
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
    # reject depth discontinuities: opposite neighbours within 10 % of the centre depth of each other
    ok &= (np.abs(d[1:-1, 2:] - d[1:-1, :-2]) < 0.1 * dd) & (np.abs(d[2:, 1:-1] - d[:-2, 1:-1]) < 0.1 * dd)
    n = n[ok]
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return n @ frame.T_world_cam[:3, :3].T

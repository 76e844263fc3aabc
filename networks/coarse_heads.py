"""The coarse search's learnable projections f1 (scene voxels) and f2 (goal-kernel voxels), IGL-Nav Sec. 3.3.

Both map a voxel's input ``[occupancy, features (C)]`` (C + 1 values) to C' channels. Each is a fixed *base*
projection plus a small MLP residual whose last layer starts at zero, so untrained heads are exactly the base:
  channel 0        occupancy (geometry: surface meets surface)
  channels 1..3    the voxel's expected colour, centred: ``colour_weight * features @ (prototypes - 0.5)``
                   (the map's features are a soft colour histogram over fixed prototype colours)
  channels 4..C'-1 zero until trained.
Empty voxels are zeroed by the caller after the projection (a projection of zeros need not be zero).
Shapes: ``(..., C + 1) -> (..., C')``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

import numpy as np
import torch
from torch import nn

DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "coarse_heads.pt"


class Projection(nn.Module):
    """One of f1 / f2: fixed base + zero-initialised residual MLP."""

    def __init__(self, feature_dim: int, out_dim: int, prototypes: np.ndarray, colour_weight: float = 1.0,
                 hidden: int = 32):
        super().__init__()
        if out_dim < 4:
            raise ValueError(f"coarse projection needs at least 4 output channels, got {out_dim}")
        cin = feature_dim + 1
        base = torch.zeros(cin, out_dim)
        base[0, 0] = 1.0
        if feature_dim:
            p = torch.as_tensor(np.asarray(prototypes, np.float32)[:feature_dim]) - 0.5  # (C, 3)
            base[1:, 1:4] = colour_weight * p
        self.register_buffer("base", base)
        self.mlp = nn.Sequential(nn.Linear(cin, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, out_dim))
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (..., C+1) -> (..., C')
        return x @ self.base + self.mlp(x)


class CoarseHeads(nn.Module):
    """f1 (scene) and f2 (goal kernel), and the weight of the goal's free-space term."""

    def __init__(self, feature_dim: int = 16, out_dim: int = 4, prototypes: Optional[np.ndarray] = None,
                 colour_weight: float = 1.0, free_weight: float = 0.5, hidden: int = 32):
        super().__init__()
        if prototypes is None:
            from iglnav_geo.networks.gaussian_predictor import PredictorConfig, prototype_colours

            prototypes = prototype_colours(PredictorConfig(feature_dim=feature_dim))
        self.hparams = {"feature_dim": feature_dim, "out_dim": out_dim, "colour_weight": colour_weight,
                        "free_weight": free_weight, "hidden": hidden}
        self.f1 = Projection(feature_dim, out_dim, prototypes, colour_weight, hidden)
        self.f2 = Projection(feature_dim, out_dim, prototypes, colour_weight, hidden)
        # log of the free-space penalty (goal sees free space where the scene is occupied)
        self.log_free = nn.Parameter(torch.tensor(float(np.log(max(free_weight, 1e-6)))))
        self.trained = False

    @property
    def free_weight(self) -> torch.Tensor:
        return torch.exp(self.log_free)

    def save(self, path: Union[str, Path], meta: Optional[dict] = None) -> None:
        from iglnav_geo.io_utils import atomic_path

        with atomic_path(path) as tmp:
            torch.save({"hparams": self.hparams, "state_dict": self.state_dict(), "meta": meta or {}}, str(tmp))

    @classmethod
    def load(cls, path: Union[str, Path]) -> "CoarseHeads":
        ckpt = torch.load(str(path), map_location="cpu", weights_only=False)
        m = cls(**ckpt["hparams"])
        m.load_state_dict(ckpt["state_dict"])
        m.trained = True
        m.meta = ckpt.get("meta", {})
        return m.eval()


def load_heads(weights: Union[str, Path, None], feature_dim: int, out_dim: int = 4, colour_weight: float = 1.0,
               free_weight: float = 0.5) -> CoarseHeads:
    """``weights``: "default" (the shipped file when present and matching C, else untrained), None (untrained:
    geometry and colour only) or a path."""
    if weights == "default":
        if DEFAULT_WEIGHTS.is_file():
            m = CoarseHeads.load(DEFAULT_WEIGHTS)
            if m.hparams["feature_dim"] == feature_dim:
                return m
        weights = None
    if weights is None:
        return CoarseHeads(feature_dim, out_dim, colour_weight=colour_weight, free_weight=free_weight).eval()
    path = Path(weights)
    if not path.is_file():
        from iglnav_geo.errors import DataError

        raise DataError("coarse head weights not found", str(path), "a .pt file written by iglnav train coarse")
    m = CoarseHeads.load(path)
    if m.hparams["feature_dim"] != feature_dim:
        from iglnav_geo.errors import DataError

        raise DataError(f"coarse head weights take {m.hparams['feature_dim']} feature channels, the map has "
                        f"{feature_dim}", str(path), "weights trained on maps with the same feature_dim")
    return m

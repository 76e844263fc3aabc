"""Standard 3DGS PLY files, as the reference 3DGS code (graphdeco-inria) writes them.

Properties, in order: x y z nx ny nz f_dc_0..2 f_rest_0..(3*(K-1)-1) opacity scale_0..2 rot_0..3, all float32,
binary little-endian; opacity is a logit, scales are natural logs, rot is (w, x, y, z); f_rest is channel-major
(all red coefficients of degree >= 1, then green, then blue), as the reference code flattens ``(N, 3, K-1)``.
Optional per-Gaussian features are stored as extra properties ``feat_0..C-1`` after rot_3 (viewers ignore them).

A map below SH degree 3 is written with its higher bands as zeros, so the file always holds the 45 ``f_rest_*``
of degree 3: the reference loader (``GaussianModel.load_ply``, max_sh_degree 3 by default, as its viewers use)
asserts exactly that count and refuses a file without them. Checked with the PyPI ``gaussian-splatting`` package's
``GaussianModel(3).load_ply`` (tests/test_gaussians_ply.py). Reading trims trailing all-zero bands again, so a
degree-0 map loads as degree 0.
"""
from __future__ import annotations

from pathlib import Path
from typing import Union

import numpy as np

from iglnav_geo.errors import DataError
from iglnav_geo.gaussians.types import Gaussians
from iglnav_geo.io_utils import atomic_path

_EPS = 1e-7


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(p.astype(np.float64), _EPS, 1 - _EPS)
    return np.log(p / (1 - p))


VIEWER_SH_DEGREE = 3  # the reference code's default: its loader asserts 3 * ((3 + 1) ** 2 - 1) = 45 f_rest_*


def save_ply(path: Union[str, Path], g: Gaussians, sh_degree: int = VIEWER_SH_DEGREE) -> None:
    """Write ``g`` as a standard 3DGS PLY (atomically: temp name, then rename), its SH padded with zero bands up to
    ``sh_degree`` (default 3, what viewers expect; a higher-degree ``g`` is written as it is)."""
    from plyfile import PlyData, PlyElement

    g = g.numpy()
    n = len(g)
    k = max(g.sh.shape[1], (sh_degree + 1) ** 2)
    sh = np.zeros((n, k, 3), np.float32)
    sh[:, :g.sh.shape[1]] = g.sh
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * (k - 1))]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    c = 0 if g.features is None else g.features.shape[1]
    names += [f"feat_{i}" for i in range(c)]
    cols = [g.means, np.zeros((n, 3)), sh[:, 0, :],
            np.transpose(sh[:, 1:, :], (0, 2, 1)).reshape(n, -1),
            _logit(g.opacities)[:, None], np.log(np.maximum(g.scales, 1e-12)), g.quats]
    if c:
        cols.append(g.features)
    data = np.concatenate([np.asarray(a, dtype=np.float32).reshape(n, -1) for a in cols], axis=1)
    arr = np.empty(n, dtype=[(nm, "<f4") for nm in names])
    for i, nm in enumerate(names):
        arr[nm] = data[:, i]
    with atomic_path(path) as tmp:
        PlyData([PlyElement.describe(arr, "vertex")], text=False).write(str(tmp))


def load_ply(path: Union[str, Path]) -> Gaussians:
    """Read a 3DGS PLY (ours or any tool's that follows the reference layout)."""
    from plyfile import PlyData

    path = Path(path)
    if not path.is_file():
        raise DataError("Gaussian map file not found", str(path), "a 3DGS .ply file")
    try:
        ply = PlyData.read(str(path))
        v = ply["vertex"]
    except Exception as e:  # plyfile raises several types for corrupt files
        raise DataError(f"cannot read PLY ({type(e).__name__}: {e})", str(path), "a 3DGS .ply file") from None
    props = [p.name for p in v.properties]
    need = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
            "rot_0", "rot_1", "rot_2", "rot_3"]
    missing = [p for p in need if p not in props]
    if missing:
        raise DataError(f"PLY lacks 3DGS properties {', '.join(missing)}", str(path),
                        "x y z f_dc_* opacity scale_* rot_* (the reference 3DGS layout)")
    n = v.count

    def col(name):
        return np.asarray(v[name], dtype=np.float32)

    means = np.stack([col("x"), col("y"), col("z")], 1)
    dc = np.stack([col(f"f_dc_{i}") for i in range(3)], 1)
    rest_names = sorted((p for p in props if p.startswith("f_rest_")), key=lambda s: int(s.split("_")[-1]))
    if len(rest_names) % 3:
        raise DataError(f"PLY has {len(rest_names)} f_rest properties", str(path), "a multiple of 3")
    kr = len(rest_names) // 3
    rest = (np.stack([col(p) for p in rest_names], 1).reshape(n, 3, kr).transpose(0, 2, 1) if kr
            else np.zeros((n, 0, 3), np.float32))
    sh = np.concatenate([dc[:, None, :], rest], axis=1)
    degree = int(round(np.sqrt(sh.shape[1]))) - 1
    if (degree + 1) ** 2 != sh.shape[1]:
        raise DataError(f"PLY has {len(rest_names)} f_rest properties", str(path),
                        "3 * ((d + 1)^2 - 1) for an SH degree d (0, 9, 24 or 45)")
    while degree > 0 and not np.any(sh[:, degree ** 2:]):  # bands written as zero padding (see save_ply)
        degree -= 1
    sh = np.ascontiguousarray(sh[:, :(degree + 1) ** 2])
    opac = (1.0 / (1.0 + np.exp(-col("opacity").astype(np.float64)))).astype(np.float32)
    scales = np.exp(np.stack([col(f"scale_{i}") for i in range(3)], 1))
    quats = np.stack([col(f"rot_{i}") for i in range(4)], 1)
    feat_names = sorted((p for p in props if p.startswith("feat_")), key=lambda s: int(s.split("_")[-1]))
    feats = np.stack([col(p) for p in feat_names], 1) if feat_names else None
    arrays = {"means": means, "scales": scales, "quats": quats, "sh": sh}
    for name, a in arrays.items():
        if not np.all(np.isfinite(a)):
            raise DataError(f"PLY {name} hold NaN or infinite values", str(path), "finite numbers")
    return Gaussians(means, quats, scales, opac, sh, feats)

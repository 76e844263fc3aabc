import numpy as np
import pytest

from iglnav_geo.errors import DataError
from iglnav_geo.gaussians.ply import load_ply, save_ply
from iglnav_geo.gaussians.types import Gaussians, concat


def _random(rng, n=50, deg=1, c=4):
    k = (deg + 1) ** 2
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return Gaussians(rng.normal(size=(n, 3)).astype(np.float32), q.astype(np.float32),
                     rng.uniform(0.001, 0.2, (n, 3)).astype(np.float32), rng.uniform(0.01, 0.99, n).astype(np.float32),
                     rng.normal(size=(n, k, 3)).astype(np.float32), rng.normal(size=(n, c)).astype(np.float32))


def test_ply_fields_and_round_trip(tmp_path, rng):
    from plyfile import PlyData

    g = _random(rng)
    p = tmp_path / "map.ply"
    save_ply(p, g)
    names = [q.name for q in PlyData.read(str(p))["vertex"].properties]
    assert names[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    assert names[9:18] == [f"f_rest_{i}" for i in range(9)]
    assert names[18:26] == ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    raw = PlyData.read(str(p))["vertex"]
    np.testing.assert_allclose(raw["opacity"], np.log(g.opacities / (1 - g.opacities)), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(raw["scale_1"], np.log(g.scales[:, 1]), rtol=1e-5, atol=1e-5)
    # channel-major f_rest: f_rest_0..2 are the red coefficients of degree 1
    np.testing.assert_allclose(raw["f_rest_1"], g.sh[:, 2, 0], rtol=1e-6)
    h = load_ply(p)
    for name in ("means", "quats", "scales", "opacities", "sh", "features"):
        np.testing.assert_allclose(getattr(h, name), getattr(g, name), rtol=1e-4, atol=1e-6)
    assert not list(tmp_path.glob(".*tmp*")), "temporary file left behind"


def test_concat_and_subset(rng):
    a, b = _random(rng, 10), _random(rng, 5)
    c = concat([a, b])
    assert len(c) == 15 and c.features.shape == (15, 4)
    assert len(c.subset(c.opacities > 2)) == 0


def test_bad_ply(tmp_path):
    p = tmp_path / "x.ply"
    p.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n")
    with pytest.raises(DataError, match="lacks 3DGS properties"):
        load_ply(p)
    with pytest.raises(DataError, match="not found"):
        load_ply(tmp_path / "none.ply")

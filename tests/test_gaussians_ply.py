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
    assert names[9:54] == [f"f_rest_{i}" for i in range(45)]  # degree 1 padded to the viewers' degree 3
    assert names[54:62] == ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    raw = PlyData.read(str(p))["vertex"]
    np.testing.assert_allclose(raw["opacity"], np.log(g.opacities / (1 - g.opacities)), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(raw["scale_1"], np.log(g.scales[:, 1]), rtol=1e-5, atol=1e-5)
    # channel-major f_rest: f_rest_0..14 are the red coefficients of degrees 1..3, f_rest_15.. the green ones
    np.testing.assert_allclose(raw["f_rest_1"], g.sh[:, 2, 0], rtol=1e-6)
    np.testing.assert_allclose(raw["f_rest_16"], g.sh[:, 2, 1], rtol=1e-6)
    assert not np.any(raw["f_rest_3"]) and not np.any(raw["f_rest_44"])  # the zero bands of degrees 2 and 3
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


def test_degree0_map_has_the_45_f_rest_viewers_expect_and_loads_as_degree0(tmp_path, rng):
    from plyfile import PlyData

    g = _random(rng, deg=0, c=0)
    save_ply(tmp_path / "m.ply", g)
    names = [q.name for q in PlyData.read(str(tmp_path / "m.ply"))["vertex"].properties]
    assert sum(n.startswith("f_rest_") for n in names) == 45
    h = load_ply(tmp_path / "m.ply")
    assert h.sh.shape == (50, 1, 3) and h.features is None
    np.testing.assert_allclose(h.sh, g.sh, rtol=1e-6)


def test_bad_f_rest_count(tmp_path, rng):
    from plyfile import PlyData, PlyElement

    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "f_rest_0", "f_rest_1", "f_rest_2", "f_rest_3",
             "f_rest_4", "f_rest_5", "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    arr = np.zeros(2, dtype=[(n, "<f4") for n in names])
    PlyData([PlyElement.describe(arr, "vertex")]).write(str(tmp_path / "b.ply"))
    with pytest.raises(DataError, match="6 f_rest"):
        load_ply(tmp_path / "b.ply")


def test_reference_3dgs_loader_reads_our_map(tmp_path, rng, monkeypatch):
    """The PyPI ``gaussian-splatting`` package's ``GaussianModel(3).load_ply`` (the reference code's loader, which
    asserts 45 f_rest_*). Its CUDA rasterizer modules cannot load on a CPU torch; load_ply does not use them, so they
    are replaced by empty modules. Skips when the package is not installed (it is not a dependency)."""
    import importlib.util
    import sys
    import types

    if importlib.util.find_spec("gaussian_splatting") is None:
        pytest.skip("gaussian-splatting (PyPI) is not installed")
    for name in ("gaussian_splatting.diff_gaussian_rasterization", "gaussian_splatting.simple_knn._C"):
        try:
            importlib.import_module(name)
        except (ImportError, OSError):
            stub = types.ModuleType(name)
            stub.GaussianRasterizationSettings = stub.GaussianRasterizer = stub.distCUDA2 = None
            monkeypatch.setitem(sys.modules, name, stub)
    from gaussian_splatting.gaussian_model import GaussianModel

    g = _random(rng, deg=0, c=4)
    save_ply(tmp_path / "map.ply", g)
    m = GaussianModel(3)
    m.load_ply(str(tmp_path / "map.ply"))
    np.testing.assert_allclose(m._xyz.detach().numpy(), g.means, rtol=1e-6)
    np.testing.assert_allclose(m._features_dc.detach().numpy()[:, 0], g.sh[:, 0], rtol=1e-6)
    assert m._features_rest.shape == (50, 15, 3) and not m._features_rest.detach().numpy().any()
    np.testing.assert_allclose(m._rotation.detach().numpy(), g.quats, rtol=1e-6)

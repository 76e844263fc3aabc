"""The package list in setup.cfg must name every package (find: cannot see the package_dir mapping)."""
from __future__ import annotations

import configparser
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _declared() -> set[str]:
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    return {p.strip() for p in cfg["options"]["packages"].split("\n") if p.strip()}


def _on_disk() -> set[str]:
    found = set()
    for top, name in (("iglnav_geo", "iglnav_geo"), ("networks", "iglnav_geo.networks"),
                      ("pipelines", "iglnav_geo.pipelines")):
        for init in (ROOT / top).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / top)
            found.add(".".join([name, *rel.parts]) if rel.parts else name)
    return found


def test_every_package_is_declared():
    missing = _on_disk() - _declared()
    assert not missing, f"add to setup.cfg [options] packages: {sorted(missing)}"


def test_import_is_light():
    code = ("import sys, iglnav_geo, iglnav_geo.cli; "
            "heavy = [m for m in ('open3d', 'gtsam', 'pycolmap', 'kiss_icp', 'torch', 'cv2') if m in sys.modules]; "
            "print(','.join(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"import iglnav_geo pulled in heavy modules: {out}"


def test_networks_and_pipelines_are_subpackages():
    import iglnav_geo.networks
    import iglnav_geo.pipelines

    assert Path(iglnav_geo.networks.__file__).parent.name == "networks"
    assert Path(iglnav_geo.pipelines.__file__).parent.name == "pipelines"


# ------------------------------------------------------------------------------------------ reproducible installs
KEY_PACKAGES = ("numpy", "opencv-python-headless", "open3d", "gtsam", "pycolmap", "kiss-icp", "numba", "torch",
                "scikit-fmm", "scipy", "PyYAML")


def _norm(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def _constraints() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, sep, version = line.partition("==")
            assert sep, f"constraints.txt: '{line}' is not an exact pin NAME==VERSION"
            pins[_norm(name)] = version.strip()
    return pins


def _requirements(section: str = "install_requires", extra: str | None = None) -> list:
    from packaging.requirements import Requirement

    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    text = cfg["options"][section] if extra is None else cfg["options.extras_require"][extra]
    lines = [line.strip() for line in text.splitlines()]
    return [Requirement(line) for line in lines if line and not line.startswith("#")]


def test_installed_key_packages_are_the_constrained_versions():
    from importlib.metadata import version

    pins = _constraints()
    wrong = {}
    for name in KEY_PACKAGES:
        assert _norm(name) in pins, f"constraints.txt pins no {name}"
        have = version(name).split("+")[0]          # torch 2.13.0+cpu is the pin torch==2.13.0
        if have != pins[_norm(name)]:
            wrong[name] = (have, pins[_norm(name)])
    assert not wrong, f"installed vs constraints.txt: {wrong}; re-run scripts/setup.sh"


def test_constraints_pin_every_declared_dependency_inside_its_range():
    from packaging.version import Version

    pins = _constraints()
    for req in _requirements() + _requirements(extra="dev"):
        name = _norm(req.name)
        assert name in pins, f"constraints.txt pins no {req.name} (setup.cfg asks for {req})"
        assert req.specifier.contains(Version(pins[name]), prereleases=True), \
            f"constraints.txt {req.name}=={pins[name]} is outside setup.cfg's {req}"


def test_every_third_party_import_of_the_library_is_declared():
    """Imports of iglnav_geo, networks and pipelines (also those inside functions) name a distribution that
    install_requires declares, or one of an extra's (optional features import inside functions); an import inside
    ``try: ... except ImportError`` (or ``Exception``), or in its handler, is a fallback and may name anything;
    gsplat is the CUDA-only renderer, imported only after ``gsplat_backend.available()`` found it."""
    import ast
    from importlib.metadata import packages_distributions

    dist_of = packages_distributions()
    declared = {_norm(r.name) for r in _requirements()}
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    optional = {_norm(r.name) for extra in cfg["options.extras_require"] for r in _requirements(extra=extra)}
    optional.add("gsplat")
    undeclared = {}

    def guarded(tree) -> set:
        out = set()
        for t in ast.walk(tree):
            if isinstance(t, ast.Try) and any(
                    h.type is None or any(isinstance(n, ast.Name) and n.id in ("ImportError", "ModuleNotFoundError",
                                                                                "Exception") for n in ast.walk(h.type))
                    for h in t.handlers):
                out |= {id(n) for stmt in t.body + [s for h in t.handlers for s in h.body] for n in ast.walk(stmt)}
        return out

    for top in ("iglnav_geo", "networks", "pipelines"):
        for path in (ROOT / top).rglob("*.py"):
            tree = ast.parse(path.read_text(), str(path))
            fallback = guarded(tree)
            for node in ast.walk(tree):
                if id(node) in fallback:
                    continue
                if isinstance(node, ast.Import):
                    mods = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    mods = [node.module]
                else:
                    continue
                for mod in mods:
                    root = mod.split(".")[0]
                    if root in sys.stdlib_module_names or root in ("iglnav_geo", "networks", "pipelines"):
                        continue
                    dists = {_norm(d) for d in dist_of.get(root, [root])}
                    if not dists & (declared | optional):
                        undeclared.setdefault(root, str(path.relative_to(ROOT)))
    assert not undeclared, f"imported but not declared in setup.cfg: {undeclared}"


def test_kiss_icp_has_the_private_names_the_odometry_calls():
    """iglnav_geo/odometry/kiss.py calls kiss_icp_pybind's private names: setup.cfg bounds kiss-icp to the
    release range where they exist, called the way the odometry calls them."""
    import numpy as np
    from kiss_icp.mapping import VoxelHashMap
    from kiss_icp.pybind import kiss_icp_pybind as pb
    from kiss_icp.registration import Registration
    from kiss_icp.threshold import FixedThreshold

    for name in ("_Preprocessor", "_voxel_down_sample", "_AdaptiveThreshold", "_Vector3dVector"):
        assert hasattr(pb, name), f"kiss_icp_pybind has no {name}"
    pb._Preprocessor(10.0, 0.1, False, 1)
    thr = pb._AdaptiveThreshold(2.0, 0.1, 10.0)
    assert hasattr(thr, "_compute_threshold") or hasattr(thr, "get_threshold")
    pts = np.random.default_rng(0).uniform(0, 1, (500, 3))
    down = np.asarray(pb._voxel_down_sample(pb._Vector3dVector(pts), 0.25))
    assert 1 <= len(down) <= 64 and down.shape[1] == 3     # at most one point per 0.25 m voxel of a 1 m cube
    Registration(10, 1e-4, 1), VoxelHashMap(0.5, 10.0, 20), FixedThreshold(0.5)
    kiss = [r for r in _requirements() if _norm(r.name) == "kiss-icp"][0]
    assert "<" in str(kiss.specifier), f"setup.cfg kiss-icp {kiss.specifier} has no upper bound"


def test_setup_and_ci_use_the_constraints_and_the_linter():
    setup = (ROOT / "scripts" / "setup.sh").read_text()
    assert "constraints.txt" in setup and '"${PIN[@]}" -e' in setup
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()
          if line.strip() and not line.startswith("#")]
    assert ci.index("make lint") < ci.index("make test") < ci.index("make test-slow")


def test_the_lint_selection_catches_real_errors(tmp_path):
    """`make lint`'s flake8 configuration (setup.cfg) reports an undefined name, an unused import and a syntax
    error, and passes clean code."""
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n\n\ndef f():\n    return undefined_name\n")
    broken = tmp_path / "broken.py"
    broken.write_text("def f(:\n    pass\n")
    good = tmp_path / "good.py"
    good.write_text('"""ok"""\n\n\ndef f(x):\n    return x + 1\n')
    run = [sys.executable, "-m", "flake8", "--config", str(ROOT / "setup.cfg")]
    out = subprocess.run(run + [str(bad), str(broken)], capture_output=True, text=True).stdout
    assert "F401" in out and "F821" in out and "E999" in out, out
    res = subprocess.run(run + [str(good)], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout == "", res.stdout

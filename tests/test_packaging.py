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

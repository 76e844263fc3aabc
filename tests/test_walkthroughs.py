"""The README's walkthrough 1 (a recorded RGB-D sequence), run as a user runs it: the real `iglnav` commands as
subprocesses (odometry and the evaluation on fewer frames and goals), checking that every file the README names
is written and holds sane values (tracking and localization errors against the ground truth). Walkthrough 2 (the
notebook) is executed by tests/test_notebooks.py, walkthrough 3 (a robot replay) by tests/test_robot_walkthrough.py."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import shared_path

pytestmark = [pytest.mark.shared_data, pytest.mark.slow]

IGLNAV = str(Path(sys.executable).with_name("iglnav"))
REPO = Path(__file__).resolve().parents[1]
PNG = b"\x89PNG\r\n\x1a\n"


def _iglnav(*args, cwd=REPO, timeout=900) -> str:
    p = subprocess.run([IGLNAV, *map(str, args), "--quiet"], cwd=cwd, capture_output=True, text=True,
                       timeout=timeout)
    assert p.returncode == 0, f"iglnav {' '.join(map(str, args))}: rc {p.returncode}\n{p.stdout}\n{p.stderr}"
    return p.stdout


def _png(path: Path) -> None:
    assert path.is_file() and path.read_bytes()[:8] == PNG and path.stat().st_size > 5000, path


def _error(T_est, T_true) -> tuple[float, float]:
    A, B = np.asarray(T_est, float), np.asarray(T_true, float)
    dR = A[:3, :3].T @ B[:3, :3]
    return float(np.linalg.norm(A[:3, 3] - B[:3, 3])), \
        float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))))


@pytest.fixture(scope="module")
def data() -> Path:
    return shared_path("7scenes-redkitchen")


def test_walkthrough_recorded_sequence(data, tmp_path):
    """info -> odometry -> map -> localize a colour photo of another segment -> eval-localization (with its CDF)."""
    w = tmp_path / "wt"
    w.mkdir()
    # 1. info: the camera JSON
    out = _iglnav("info", data, "--camera-json", w / "cam.json")
    assert "7scenes, 300 frames" in out and "poses: yes" in out
    cam = json.loads((w / "cam.json").read_text())  # the colour photos' camera; the frames' is cam.depth.json
    assert (cam["width"], cam["height"], cam["fx"], cam["fy"]) == (640, 480, 525.5, 525.5)
    assert json.loads((w / "cam.depth.json").read_text())["fx"] == 585.0

    # 2. odometry against the ground truth (30 frames here, 100 in the README)
    out = _iglnav("odometry", data, "--frames", "0:30", "--method", "slam", "--out", w / "traj.txt")
    assert "ATE RMSE" in out
    side = json.loads((w / "traj.odometry.json").read_text())
    lines = [ln for ln in (w / "traj.txt").read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    assert len(lines) == 30 and all(len(ln.split()) == 8 for ln in lines)
    assert side["summary"]["frames"] == 30 and side["summary"]["lost"] == 0
    assert side["summary"]["ate_rmse_m"] < 0.03, side["summary"]["ate_rmse_m"]
    _png(w / "traj.png")

    # 3. the map, as in the README
    _iglnav("map", data, "--frames", "0:300:3", "--voxel", "0.01", "--stride", "2", "--out", w / "map")
    for f in ("map.ply", "embedding.npz", "trajectory.txt", "summary.json", "config.json"):
        assert (w / "map" / f).is_file(), f
    summary = json.loads((w / "map" / "summary.json").read_text())
    assert summary["frames_in_map"] == 100 and summary["gaussians"] > 300_000
    _png(w / "map" / "preview.png")

    # 4. localize frame 330 (the other segment): the colour photo with its own camera, from info
    photo = shared_path("7scenes-redkitchen-300-499") / "frame-000030.color.jpg"
    _iglnav("localize", w / "map", "--goal-rgb", photo, "--goal-camera", w / "cam.json", "--matcher", "sift",
            "--out", w / "pose.json")
    pose = json.loads((w / "pose.json").read_text())
    from iglnav_geo.data import open_dataset

    _, T_true = open_dataset(shared_path("7scenes-redkitchen-300-499")).goal_image(30)
    assert pose["status"] == "localized", pose.get("reason")
    dt, dr = _error(pose["T_world_cam"], T_true)
    assert dt < 0.10 and dr < 5.0, (dt, dr)
    _png(w / "pose.png")

    # 5. eval-localization over 2 goals (5 in the README): R.json, R.cdf.png, R.goals/
    _iglnav("eval-localization", data, "--map-frames", "0:150:5", "--goal-frames", "45:150:60",
            "--exclude-window", "10", "--stage", "fine", "--goal-source", "colour", "--out", w / "R.json")
    r = json.loads((w / "R.json").read_text())
    assert len(r["goals"]) == 2
    ok = [g for g in r["goals"] if g.get("status") == "localized"]
    assert ok, r["summary"]
    assert all(g["translation_cm"] < 10 and g["rotation_deg"] < 5 for g in ok), \
        [(g["translation_cm"], g["rotation_deg"]) for g in ok]
    assert r["summary"]["goals"] == 2 and "baseline" in r
    _png(w / "R.cdf.png")
    assert len(list((w / "R.goals").glob("*.png"))) == 2

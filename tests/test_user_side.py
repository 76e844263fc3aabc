"""The user's side: config files merged over the defaults, pictures next to the JSON, --quiet, --rerun
paths checked before any work, an example in every command's help."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from iglnav_geo.cli import main
from iglnav_geo.config import load_config_file
from iglnav_geo.errors import ConfigError
from iglnav_geo.gaussians.map import GaussianMapConfig
from test_cli_user_errors import bad, ok
from test_bad_input import _seven


# ------------------------------------------------------------------------------------------ config files
def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_a_yaml_config_merges_over_the_defaults(tmp_path):
    p = _write(tmp_path, "m.yaml", "voxel_size: 0.03\nembedding:\n  cell_size: 0.2\n")
    cfg = load_config_file(p, GaussianMapConfig)
    assert cfg.voxel_size == 0.03 and cfg.embedding.cell_size == 0.2
    d = GaussianMapConfig()
    assert cfg.stride == d.stride and cfg.embedding.z_bin == d.embedding.z_bin  # the rest keeps its defaults
    j = _write(tmp_path, "m.json", json.dumps({"config": {"stride": 2}}))  # a saved run's file works too
    assert load_config_file(j, GaussianMapConfig).stride == 2


@pytest.mark.parametrize("text, key, expected", [
    ("voxel_sise: 0.05\n", "voxel_sise", "fields of GaussianMapConfig"),         # unknown key, by name
    ("embedding:\n  zbin: 0.1\n", "zbin", "fields of PillarGridConfig"),           # nested unknown key
    ("voxel_size: big\n", "voxel_size", "a number"),                               # wrong type
    ("stride: 2.5\n", "stride", "an integer"),                                     # float for an int
    ("voxel_size: -1\n", "voxel_size", "> 0"),                                     # out of range
    ("embedding:\n  cell_size: 0\n", "cell_size", "> 0"),                          # nested out of range
    ("- 1\n- 2\n", None, "a mapping"),                                             # not a mapping
    ("voxel_size: [\n", None, "a mapping of config fields"),                       # not YAML
])
def test_a_bad_config_file_names_the_key_and_the_file(tmp_path, text, key, expected):
    p = _write(tmp_path, "bad.yaml", text)
    with pytest.raises(ConfigError) as e:
        load_config_file(p, GaussianMapConfig)
    msg = e.value.message
    assert str(p) in msg and expected in msg, msg
    if key:
        assert key in msg, msg


def test_map_takes_a_config_file_and_the_command_line_wins(tmp_path, capsys):
    seven = _seven(tmp_path / "ds", n=3)
    cfg = _write(tmp_path, "map.yaml", "frames: '0:2'\nmap:\n  voxel_size: 0.04\n  stride: 8\n")
    ok(capsys, "map", seven, "--config", cfg, "--out", tmp_path / "m", "--quiet")
    saved = json.loads((tmp_path / "m" / "config.json").read_text())
    assert saved["map"]["voxel_size"] == 0.04 and saved["map"]["stride"] == 8 and saved["frames"] == "0:2"
    summary = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert summary["frames"] == 2
    ok(capsys, "map", seven, "--config", cfg, "--stride", "16", "--out", tmp_path / "m2")
    saved2 = json.loads((tmp_path / "m2" / "config.json").read_text())
    assert saved2["map"]["stride"] == 16 and saved2["map"]["voxel_size"] == 0.04
    # the resolved config it saved is itself a valid --config
    ok(capsys, "map", seven, "--config", tmp_path / "m2" / "config.json", "--out", tmp_path / "m3")
    assert json.loads((tmp_path / "m3" / "config.json").read_text())["map"] == saved2["map"]
    # and the top view is there, with the map's colours in it (not a blank page)
    import cv2

    img = cv2.imread(str(tmp_path / "m" / "preview.png"))
    assert img is not None and img.shape[0] > 50 and (img < 250).any(axis=2).mean() > 0.01


def test_map_refuses_a_bad_config_file_and_a_rerun_path_in_no_folder(tmp_path, capsys):
    seven = _seven(tmp_path / "ds", n=3)
    cfg = _write(tmp_path, "map.yaml", "map:\n  voxel_sise: 0.04\n")
    line = bad(capsys, tmp_path, "map", seven, "--config", cfg, "--out", tmp_path / "m")
    assert "voxel_sise" in line and "map.yaml" in line
    cfg = _write(tmp_path, "map2.yaml", "map:\n  stride: many\n")
    line = bad(capsys, tmp_path, "map", seven, "--config", cfg, "--out", tmp_path / "m")
    assert "stride" in line and "map2.yaml" in line and "integer" in line
    line = bad(capsys, tmp_path, "map", seven, "--rerun", tmp_path / "nowhere" / "x.rrd", "--out", tmp_path / "m")
    assert "--rerun" in line and "nowhere" in line
    line = bad(capsys, tmp_path, "map", seven, "--rerun", tmp_path / "x.txt", "--out", tmp_path / "m")
    assert ".rrd" in line


# ------------------------------------------------------------------------------------------ pictures
def test_the_map_preview_puts_colours_where_the_gaussians_are(tmp_path):
    import cv2

    from iglnav_geo.gaussians.types import Gaussians
    from iglnav_geo.pipelines.plots import map_preview

    # a red floor patch (x, y in 0..1 m) and a blue one (x in 2..3 m); a ceiling that must not hide them
    xs, ys = np.meshgrid(np.arange(0, 1, 0.02), np.arange(0, 1, 0.02))
    red = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], 1)
    blue = red + [2.0, 0.0, 0.0]
    ceil = np.concatenate([red, blue]) + [0.0, 0.0, 2.6]
    means = np.concatenate([red, blue, ceil])
    rgb = np.concatenate([np.tile([1.0, 0, 0], (len(red), 1)), np.tile([0, 0, 1.0], (len(blue), 1)),
                          np.tile([0.5, 0.5, 0.5], (len(ceil), 1))])
    n = len(means)
    g = Gaussians.from_rgb(means, np.tile([1.0, 0, 0, 0], (n, 1)), np.full((n, 3), 0.01), np.ones(n), rgb)
    path = map_preview(g, tmp_path / "p.png", spacing_m=0.02)
    img = cv2.imread(str(path))[..., ::-1]
    h, w = img.shape[:2]
    assert w > 2 * h                                      # 3 m wide, 1 m tall
    left, right = img[h // 2, w // 6], img[h // 2, w - w // 6]
    assert left[0] > 200 and left[2] < 60, left           # red on the left (x small), not the grey ceiling
    assert right[2] > 200 and right[0] < 60, right        # blue on the right
    middle = img[h // 2, w // 2]
    assert (middle > 240).all(), middle                   # nothing between them: white


def test_odometry_and_cdf_plots_are_written(tmp_path):
    import cv2

    from iglnav_geo.pipelines.plots import localization_plots, odometry_plot

    n = 50
    t = np.linspace(0, np.pi, n)
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, 0, 3], gt[:, 1, 3] = np.cos(t), np.sin(t)
    est = gt.copy()
    est[:, :3, 3] += 0.01
    p = odometry_plot(tmp_path / "o.png", est, gt, flags=["ok"] * 45 + ["lost"] * 5)
    assert cv2.imread(str(p)).shape[1] > 800               # two panels
    goals = [{"position_error_m": float(e), "direction_error_deg": 10.0 * e, "top5_position_error_m": e / 2}
             for e in np.linspace(0.1, 3, 12)]
    p = localization_plots({"goals": goals, "info": {"stage": "coarse"}}, tmp_path / "c.png")
    assert cv2.imread(str(p)) is not None
    assert localization_plots({"goals": []}, tmp_path / "none.png") is None
    assert not list(tmp_path.glob(".*tmp*"))              # written through a temporary name, then renamed


# ------------------------------------------------------------------------------------------ help
def _commands():
    from iglnav_geo.cli import _load_commands
    from iglnav_geo.cli.app import app

    _load_commands()
    import typer.main

    group = typer.main.get_command(app)
    out = []

    def walk(cmd, path):
        subs = getattr(cmd, "commands", None)
        if subs:
            for name, sub in subs.items():
                walk(sub, path + [name])
        else:
            out.append(path)

    walk(group, [])
    return out


def test_every_command_help_shows_an_example(capsys):
    cmds = _commands()
    assert len(cmds) >= 12
    missing = []
    for path in cmds:
        rc = main(path + ["--help"])
        text = capsys.readouterr().out
        assert rc == 0
        if "Example" not in text:
            missing.append(" ".join(path))
    assert not missing, f"no example in --help of: {missing}"


def test_quiet_silences_the_progress_bar(tmp_path, capsys, monkeypatch):
    seven = _seven(tmp_path / "ds", n=3)
    monkeypatch.setenv("IGLNAV_PROGRESS", "1")  # bars on even though stderr is not a terminal here
    from iglnav_geo.cli import common

    try:
        assert main(["map", str(seven), "--out", str(tmp_path / "a"), "--stride", "8"]) == 0
        assert "mapping" in capsys.readouterr().err
        assert main(["map", str(seven), "--out", str(tmp_path / "b"), "--stride", "8", "--quiet"]) == 0
        assert "mapping" not in capsys.readouterr().err
    finally:
        common.set_quiet(False)


@pytest.mark.shared_data
def test_eval_localization_takes_a_config_file(shared_data, tmp_path, capsys):
    import iglnav_geo.pipelines.eval_localization as ev

    def oracle(ctx, goal, T_true, options):
        T = np.array(T_true)
        T[0, 3] += 0.25
        return {"T_world_cam": T, "status": "ok"}

    ev.register_stage("test-oracle", oracle)
    try:
        cfg = _write(tmp_path, "eval.yaml", "map_frames: '0:40:10'\ngoal_frames: '10:31:20'\nexclude_window: 12\n"
                                            "stage: test-oracle\ncoarse: {level: 1}\n")
        out = tmp_path / "R.json"
        ok(capsys, "eval-localization", shared_data / "7scenes-redkitchen", "--config", cfg,
           "--goal-frames", "10:11:1", "--out", out)
        res = json.loads(out.read_text())
        c = res["config"]
        assert c["map_frames"] == "0:40:10" and c["exclude_window"] == 12 and c["coarse"]["level"] == 1
        assert c["goal_frames"] == "10:11:1" and [g["frame"] for g in res["goals"]] == [10]  # the option won
        assert res["goals"][0]["nearest_map_frame_m"] > 0
        assert (tmp_path / "R.cdf.png").is_file()
        bad_cfg = _write(tmp_path, "bad.yaml", "stage: test-oracle\nexclude_windw: 3\n")
        line = bad(capsys, tmp_path, "eval-localization", shared_data / "7scenes-redkitchen", "--config", bad_cfg,
                   "--out", tmp_path / "R2.json")
        assert "exclude_windw" in line and "bad.yaml" in line
    finally:
        ev.STAGES.pop("test-oracle")


def test_navigate_takes_an_agent_config_and_logs_the_first_episode(tmp_path, capsys):
    pytest.importorskip("rerun")
    from iglnav_geo.pipelines.episodes import generate
    from iglnav_geo.rerun_log import entity_paths

    eps = tmp_path / "e.json.gz"
    generate("builtin:apartment-3", "freeview-narrow", 2, seed=0, out=str(eps))
    cfg = _write(tmp_path, "igl.yaml", "give_up_after: 12\nnavigator:\n  frontier_min_cells: 5\n")
    rrd = tmp_path / "nav.rrd"
    ok(capsys, "navigate", eps, "--agent", "igl", "--out", tmp_path / "n", "--limit", "1", "--config", cfg,
       "--rerun", rrd, "--quiet", "--no-plots")
    res = json.loads((tmp_path / "n" / "results.json").read_text())
    assert res["config"]["agent_options"]["give_up_after"] == 12
    assert res["episodes"][0]["error"] is None and res["episodes"][0]["steps"] <= 13
    paths = entity_paths(rrd)
    assert {"/world/agent/camera", "/world/trajectory", "/world/goal/camera", "/world/map"} <= paths, paths
    bad_cfg = _write(tmp_path, "bad.yaml", "stoper_tau: 3\n")
    line = bad(capsys, tmp_path, "navigate", eps, "--agent", "igl", "--out", tmp_path / "n2", "--config", bad_cfg)
    assert "stoper_tau" in line and "bad.yaml" in line
    line = bad(capsys, tmp_path, "navigate", eps, "--agent", "match-only", "--out", tmp_path / "n2", "--config",
               bad_cfg)
    assert "stoper_tau" in line and "match-only" in line


def test_every_command_with_a_progress_bar_has_quiet():
    import inspect

    import typer.main

    from iglnav_geo.cli import _load_commands
    from iglnav_geo.cli.app import app

    _load_commands()
    missing = []

    def walk(cmd, path):
        for name, sub in (getattr(cmd, "commands", None) or {}).items():
            walk(sub, path + [name])
        cb = getattr(cmd, "callback", None)
        if cb is not None and not getattr(cmd, "commands", None):
            src = inspect.getsource(cb)
            if "progress(" in src and "quiet" not in {p.name for p in cmd.params}:
                missing.append(" ".join(path))

    walk(typer.main.get_command(app), [])
    assert not missing, f"progress bar without --quiet: {missing}"


def test_map_logs_frames_the_growing_map_and_the_path_to_rerun(tmp_path, capsys):
    pytest.importorskip("rerun")
    from iglnav_geo.rerun_log import entity_paths

    seven = _seven(tmp_path / "ds", n=3)
    rrd = tmp_path / "map.rrd"
    ok(capsys, "map", seven, "--out", tmp_path / "m", "--stride", "8", "--rerun", rrd)
    paths = entity_paths(rrd)
    assert {"/world/agent/camera", "/world/map", "/world/trajectory", "/metrics/gaussians"} <= paths, paths


def test_demo_and_robot_refuse_a_bad_agent_config(tmp_path, capsys):
    cfg = _write(tmp_path, "a.yaml", "stoper_tau: 3\n")
    line = bad(capsys, tmp_path, "demo", "--out", tmp_path / "d", "--config", cfg)
    assert "stoper_tau" in line and "a.yaml" in line
    seven = _seven(tmp_path / "ds", n=3)
    line = bad(capsys, tmp_path, "run-robot", seven, "--agent", "igl", "--out", tmp_path / "r", "--config", cfg)
    assert "stoper_tau" in line and "a.yaml" in line


def test_episodes_take_a_protocol_config_file(tmp_path, capsys):
    from iglnav_geo.sim.episodes import load_episodes

    cfg = _write(tmp_path, "p.yaml", "max_steps: 300\ngoal_hfov_range_deg: [60, 70]\n")
    ok(capsys, "episodes", "builtin:apartment-3", "--protocol", "freeview-narrow", "--n", "3", "--config", cfg,
       "--out", tmp_path / "e.json.gz")
    es = load_episodes(tmp_path / "e.json.gz")
    assert es.protocol.max_steps == 300 and es.protocol.name == "freeview-narrow"
    assert all(59.5 <= np.degrees(e.goal_camera.camera.hfov) <= 70.5 for e in es.episodes)
    cfg = _write(tmp_path, "bad.yaml", "max_steps: -1\n")
    line = bad(capsys, tmp_path, "episodes", "builtin:apartment-3", "--config", cfg, "--out", tmp_path / "e2.json")
    assert "max_steps" in line and "bad.yaml" in line

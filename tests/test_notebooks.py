"""Both notebooks are executed (nbclient) on their built-in examples at a small size: their figures are inline
(``image/png`` outputs), at least as many as the notebook's first cell promises, and the numbers they print come
from the run they made."""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import nbclient
import nbformat
import pytest

import ipykernel  # noqa: F401  (the kernel nbclient starts)

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"


def _execute(path: Path, env: dict, monkeypatch, cwd: Path = ROOT):
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    nb = nbformat.read(str(path), as_version=4)
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(cwd)}})
    client.execute()
    return nb


def _outputs(nb) -> str:
    text = []
    for c in nb.cells:
        for o in c.get("outputs", []):
            text.append(o.get("text", "") or str(o.get("data", {}).get("text/plain", "")))
    return "\n".join(text)


def _images(nb) -> int:
    return sum("image/png" in o.get("data", {}) for c in nb.cells for o in c.get("outputs", []))


def _promised(path: Path, with_what: str) -> int:
    """The figure count a notebook's first markdown cell promises: "**... at least N ...**"."""
    first = nbformat.read(str(path), as_version=4).cells[0].source
    m = re.search(r"\*\*Figures[^*]*?at least (\d+)" + with_what, first, re.S)
    assert m, f"{path.name}: the first cell promises no figure count"
    return int(m.group(1))


def test_notebooks_draw_inline_and_write_no_files_outside_their_work_folder():
    for path in NOTEBOOKS.glob("*.ipynb"):
        nb = nbformat.read(str(path), as_version=4)
        code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
        assert "%matplotlib inline" in code, path.name
        assert 'matplotlib.use("Agg")' not in code and "savefig" not in code and "mkdtemp" not in code, path.name


def test_episodes_notebook_runs_and_reports_the_oracle(monkeypatch, tmp_path):
    path = NOTEBOOKS / "episodes.ipynb"
    nb = _execute(path, {"IGLNAV_NB_EPISODES": "3", "IGLNAV_RESULTS": "", "IGLNAV_NB_AGENTS": "oracle,random",
                         "IGLNAV_NB_WORK": str(tmp_path)}, monkeypatch)
    out = _outputs(nb)
    assert "freeview-narrow" in out
    oracle = [line for line in out.splitlines() if line.startswith("oracle ") and "freeview-narrow" in line]
    assert oracle and " 1.000 " in oracle[0], out  # the oracle reaches every goal: SR 1.000
    assert "difficulty" in out and "SR=" in out
    assert "drew 6 paths over 3 episodes" in out, out       # both agents' paths on each episode
    assert "no stopper decisions" in out                    # neither agent has a stopper
    promised = _promised(path, "")
    assert promised == 3 and _images(nb) >= promised, (_images(nb), promised)
    assert (tmp_path / "oracle" / "results.json").is_file()  # the example's runs land in IGLNAV_NB_WORK


@pytest.mark.slow
def test_episodes_notebook_shows_the_igl_stoppers_decisions(monkeypatch, tmp_path):
    nb = _execute(NOTEBOOKS / "episodes.ipynb", {"IGLNAV_NB_EPISODES": "1", "IGLNAV_RESULTS": "",
                                                  "IGLNAV_NB_AGENTS": "igl", "IGLNAV_NB_WORK": str(tmp_path)},
                  monkeypatch)
    out = _outputs(nb)
    assert "drew 1 paths over 1 episodes" in out, out
    assert "igl episode" in out and "stopper checks" in out, out
    assert _images(nb) >= 4                                 # the stopper's decisions are the 4th figure


LOC_GOALS = 3   # the first 3 goals of the built-in design: on the walk, turned 135 deg, blurred 6 px


@pytest.fixture(scope="module")
def localization_example(tmp_path_factory):
    work = tmp_path_factory.mktemp("loc_example")
    mp = pytest.MonkeyPatch()
    try:
        nb = _execute(NOTEBOOKS / "localization_error.ipynb",
                      {"IGLNAV_NB_GOALS": str(LOC_GOALS), "IGLNAV_RESULTS": "", "IGLNAV_NB_WORK": str(work)}, mp)
    finally:
        mp.undo()
    return nb, work


def test_localization_notebook_example_shows_goals_localized_and_not_with_their_causes(localization_example):
    nb, work = localization_example
    out = _outputs(nb)
    r = json.loads((work / "R.json").read_text())
    goals = r["goals"]
    assert len(goals) == LOC_GOALS
    ok = [g for g in goals if g.get("translation_cm") is not None]
    assert 0 < len(ok) < LOC_GOALS, [(g["name"], g.get("status")) for g in goals]   # working and failing
    assert f"localized {len(ok)} of {LOC_GOALS}" in out, out
    for g in ok:                                            # a localized goal is within 5 cm / 5 deg
        assert g["translation_cm"] <= 5.0 and g["rotation_deg"] <= 5.0, g["name"]
    assert ("stage kind fine: factors recorded (and varying): ['nearest_map_frame_m', 'mapped_fraction', "
            "'viewpoint_change_deg', 'blur_px']") in out, out    # one goal camera: the HFOV does not vary
    # the factors are measured from the goals' poses: the turned goal's viewpoint change is its 135 deg turn, and
    # the map has seen less of its view than of the goal on the walk
    turned = next(g for g in goals if g["name"] == "turn-135deg")
    on_walk = next(g for g in goals if g["name"] == "on-walk")
    assert turned["viewpoint_change_deg"] == pytest.approx(135.0, abs=0.5)
    assert on_walk["viewpoint_change_deg"] == pytest.approx(0.0, abs=0.5)
    assert turned["mapped_fraction"] < on_walk["mapped_fraction"] - 0.3
    assert 0.0 <= min(g["mapped_fraction"] for g in goals) <= max(g["mapped_fraction"] for g in goals) <= 1.0
    assert " summary " in out and " baseline " in out       # ours beside the baseline, from the same run
    assert f"{LOC_GOALS} of {LOC_GOALS} worst goals have a picture" in out, out
    promised = _promised(NOTEBOOKS / "localization_error.ipynb", " with the built-in example")
    assert promised == 4 and _images(nb) >= promised, (_images(nb), promised)


@pytest.mark.slow
def test_localization_notebook_full_example_localizes_most_goals_and_fails_where_the_view_was_not_mapped(
        monkeypatch, tmp_path):
    """The whole built-in design (10 goals): the goals beside the walk, turned up to 45 deg or blurred up to 3 px
    are localized within 5 cm / 5 deg; the map has seen under half of the views turned 90 and 135 deg."""
    nb = _execute(NOTEBOOKS / "localization_error.ipynb", {"IGLNAV_RESULTS": "", "IGLNAV_NB_WORK": str(tmp_path)},
                  monkeypatch)
    goals = {g["name"]: g for g in json.loads((tmp_path / "R.json").read_text())["goals"]}
    assert len(goals) == 10
    ok = {n for n, g in goals.items() if g.get("translation_cm") is not None and g["translation_cm"] <= 5.0}
    assert {"on-walk", "left-0.3m", "right-0.6m", "turn-20deg", "blur-1.5px"} <= ok, sorted(ok)
    assert goals["turn-90deg"]["mapped_fraction"] < 0.5 and goals["turn-135deg"]["mapped_fraction"] < 0.5
    assert goals["turn-135deg"].get("translation_cm") is None            # nothing of its view is mapped
    assert _images(nb) >= 4


def test_localization_notebook_reads_moved_runs_and_keeps_coarse_and_fine_apart(localization_example, monkeypatch,
                                                                                 tmp_path):
    """R.json moved to another folder with its R.goals/ (picture paths made relative, as an older writer left
    them) still finds its pictures; a coarse run beside it gets its own figures in metres."""
    _, work = localization_example
    moved = tmp_path / "elsewhere"
    shutil.copytree(work / "R.goals", moved / "R.goals")
    r = json.loads((work / "R.json").read_text())
    for g in r["goals"]:
        g["picture"] = f"R.goals/{Path(g['picture']).name}"
    (moved / "R.json").write_text(json.dumps(r))
    coarse = {"config": {"stage": "coarse"},
              "summary": {"goals": 2, "median_position_error_m": 0.4, "median_direction_error_deg": 12.0,
                          "recall_1m_30deg": 1.0, "seconds_per_goal": 1.0},
              "goals": [{"name": f"frame-{i}", "position_error_m": e, "direction_error_deg": d,
                         "nearest_map_frame_m": n, "hfov_deg": 60.0}
                        for i, (e, d, n) in enumerate(((0.3, 10.0, 0.2), (0.5, 14.0, 0.6)))]}
    coarse["goals"][1]["hfov_deg"] = 75.0
    (tmp_path / "C.json").write_text(json.dumps(coarse))
    nb = _execute(NOTEBOOKS / "localization_error.ipynb",
                  {"IGLNAV_RESULTS": f"{moved / 'R.json'},{tmp_path / 'C.json'}"}, monkeypatch, cwd=tmp_path)
    out = _outputs(nb)
    assert f"{LOC_GOALS} of {LOC_GOALS} worst goals have a picture" in out, out
    assert "--- stage kind fine" in out and "--- stage kind coarse" in out, out
    assert "stage kind coarse: factors recorded (and varying): ['nearest_map_frame_m', 'hfov_deg']" in out, out
    assert "(your own runs: no top-down view)" in out
    # fine: CDF, causes, gallery; coarse: CDF, causes (no pictures): each kind on its own axes
    assert _images(nb) == 5, _images(nb)

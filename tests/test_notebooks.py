"""Notebooks are executed on small data (DESIGN: notebooks/ are executed by the tests)."""
from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _execute(path: Path, env: dict, monkeypatch) -> "object":
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    nb = nbformat.read(str(path), as_version=4)
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    return nb


def _outputs(nb) -> str:
    text = []
    for c in nb.cells:
        for o in c.get("outputs", []):
            text.append(o.get("text", "") or str(o.get("data", {}).get("text/plain", "")))
    return "\n".join(text)


def test_episodes_notebook_runs_and_reports_the_oracle(monkeypatch):
    nb = _execute(ROOT / "notebooks" / "episodes.ipynb",
                  {"IGLNAV_NB_EPISODES": "3", "IGLNAV_RESULTS": "", "IGLNAV_NB_AGENTS": "oracle,random"}, monkeypatch)
    out = _outputs(nb)
    assert "freeview-narrow" in out
    oracle = [line for line in out.splitlines() if line.startswith("oracle ") and "freeview-narrow" in line]
    assert oracle and " 1.000 " in oracle[0], out  # the oracle reaches every goal: SR 1.000
    assert "difficulty" in out and "SR=" in out
    assert "drew 6 paths over 3 episodes" in out, out       # both agents' paths on each episode
    assert "no stopper decisions" in out                    # neither agent has a stopper


@pytest.mark.slow
def test_episodes_notebook_shows_the_igl_stoppers_decisions(monkeypatch):
    nb = _execute(ROOT / "notebooks" / "episodes.ipynb",
                  {"IGLNAV_NB_EPISODES": "1", "IGLNAV_RESULTS": "", "IGLNAV_NB_AGENTS": "igl"}, monkeypatch)
    out = _outputs(nb)
    assert "drew 1 paths over 1 episodes" in out, out
    assert "igl episode" in out and "stopper checks" in out, out


@pytest.mark.slow
def test_localization_error_notebook_runs_on_a_small_fine_evaluation(monkeypatch):
    nb = _execute(ROOT / "notebooks" / "localization_error.ipynb", {"IGLNAV_NB_GOALS": "2", "IGLNAV_RESULTS": ""},
                  monkeypatch)
    out = _outputs(nb)
    assert "2 goals, stage fine" in out, out
    ours = [line for line in out.splitlines() if " summary " in line]
    base = [line for line in out.splitlines() if " baseline " in line]
    assert ours and base, out                              # ours beside the baseline, from the same run
    assert "wrote" in out and "cdf.png" in out
    assert "factors recorded: ['mapped_fraction', 'hfov_deg']" in out, out
    assert "2 of 2 worst goals have a picture" in out, out

"""The benchmark's tables: the paper's layout per FOV split and difficulty; an episode that raised is a failure."""
from __future__ import annotations


def test_tables_count_errors_as_failures():
    from iglnav_geo.pipelines.benchmark import markdown, tables

    def row(fov, diff, success, spl, error=None):
        return {"protocol": f"freeview-{fov}", "fov_split": fov, "difficulty": diff, "scene_source": "procedural",
                "success": None if error else success, "spl": None if error else spl, "error": error}

    rows = {"igl": [row("narrow", "easy", 1.0, 0.8), row("narrow", "easy", 0.0, 0.0),
                    row("narrow", "hard", 0, 0, error="ValueError: x"), row("wide", "medium", 1.0, 0.5)]}
    t = tables(rows)
    n = t["freeview"]["igl"]["narrow"]
    assert n["easy"] == {"episodes": 2, "sr": 0.5, "spl": 0.4, "errors": 0}
    assert n["hard"]["episodes"] == 1 and n["hard"]["sr"] == 0.0 and n["hard"]["errors"] == 1
    assert abs(n["overall"]["sr"] - 1 / 3) < 1e-12 and n["overall"]["errors"] == 1
    assert t["freeview"]["igl"]["wide"]["overall"]["sr"] == 1.0
    md = markdown(t, {"episodes_freeview": 4, "episodes_habitat": 0, "agent_pose": "gt"})
    assert "| igl | 50.0 | 0.40 |" in md

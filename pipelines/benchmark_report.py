"""``iglnav benchmark --report``: the published navigation tables, generated from result files.

Steps:
  1. sources: every ``results.json`` of an ``iglnav navigate`` run (a run folder, a benchmark folder holding
     ``runs/AGENT/FILE/results.json``, or the file itself), a ``summary.json`` (aggregate only: no per-episode rows),
     or a per-episode CSV in this module's layout (:data:`CSV_COLUMNS`); ``AGENT=PATH`` names the agent where the
     source does not (a CSV without an ``agent`` column);
  2. rows: one per episode, normalised to the keys :func:`iglnav_geo.pipelines.benchmark.tables` reads
     (``protocol``, ``fov_split``, ``difficulty``, ``scene_source``, ``success``, ``spl``, ``error``) plus the
     CSV's columns;
  3. output: a markdown page (the paper's Easy / Medium / Hard / Overall x SR / SPL layout per FOV split, the
     Habitat table, one row per episode file, cost per episode) and the per-episode CSV of every row.

A source may carry provenance (``date``, ``commit``, ``cpu``, ``command``, ``data``): ``results.json``'s
``"provenance"`` object, or a side file ``NAME.provenance.json`` next to it (next to a CSV: ``X.csv`` ->
``X.provenance.json``). The page states it per source; the CSV's side file is written with the merged provenance,
so the CSV read back gives the same page.
"""
from __future__ import annotations

import csv
import json
import statistics
from pathlib import Path
from typing import Optional

from iglnav_geo.errors import ConfigError

CSV_COLUMNS = ("agent", "file", "episode", "difficulty", "fov", "success", "spl", "steps", "distance_to_goal_m",
               "path_length_m", "geodesic_m", "goal_source", "goal_localization_error_m", "seconds")
_REQUIRED = ("file", "episode", "difficulty", "success", "spl")
_PROVENANCE_KEYS = ("data", "command", "date", "commit", "cpu")


def _provenance_path(p: Path) -> Path:
    return p.with_name(p.name[:-len(".json")] + ".provenance.json") if p.name.endswith(".json") \
        else p.with_suffix(".provenance.json")


def _read_provenance(p: Path, inline: Optional[dict] = None) -> dict:
    side = _provenance_path(p)
    out = dict(inline or {})
    if side.is_file():
        try:
            out.update(json.loads(side.read_text()))
        except ValueError as e:
            raise ConfigError(f"unreadable provenance ({e})", str(side), "a JSON object") from None
    return {k: out[k] for k in _PROVENANCE_KEYS if out.get(k) is not None}


def _protocol_of(file: str) -> str:
    for p in ("freeview-narrow", "freeview-wide", "habitat", "nrns"):
        if file.endswith(p):
            return p
    return ""


def _fov_of(protocol: str) -> Optional[str]:
    return protocol.split("-", 1)[1] if protocol.startswith("freeview-") else None


def _source_of(file: str) -> str:
    return "procedural" if file.startswith("apartment-") else file.rsplit("_", 1)[0]


def _num(v):
    return None if v in (None, "") else float(v)


def _row_from_csv(d: dict, agent: Optional[str], where: str) -> dict:
    miss = [k for k in _REQUIRED if k not in d]
    if miss:
        raise ConfigError(f"missing columns {miss}", where, f"the columns {', '.join(CSV_COLUMNS)}")
    a = d.get("agent") or agent
    if not a:
        raise ConfigError("no agent column", where, "an 'agent' column, or the source given as AGENT=FILE")
    protocol = _protocol_of(d["file"])
    return {"agent": a, "file": d["file"], "episode_id": str(d["episode"]), "difficulty": d["difficulty"],
            "protocol": protocol, "fov_split": d.get("fov") or _fov_of(protocol),
            "scene_source": _source_of(d["file"]), "success": _num(d["success"]), "spl": _num(d["spl"]),
            "steps": None if d.get("steps") in (None, "") else int(float(d["steps"])),
            "distance_to_goal": _num(d.get("distance_to_goal_m")), "path_length": _num(d.get("path_length_m")),
            "geodesic_distance": _num(d.get("geodesic_m")), "goal_source": d.get("goal_source") or None,
            "goal_localization_error_m": _num(d.get("goal_localization_error_m")), "seconds": _num(d.get("seconds")),
            "error": d.get("error") or None}


def row_from_results(r: dict, agent: str, file: str, protocol: str) -> dict:
    """One episode of a navigate ``results.json`` (or a benchmark job's rows) as a report row."""
    err = r.get("goal_localization_error")
    rep = r.get("agent") if isinstance(r.get("agent"), dict) else {}
    return {"agent": agent, "file": file, "episode_id": str(r.get("episode_id")), "difficulty": r.get("difficulty"),
            "protocol": protocol, "fov_split": r.get("fov_split") or _fov_of(protocol),
            "scene_source": r.get("scene_source") or _source_of(file), "success": r.get("success"),
            "spl": r.get("spl"), "steps": r.get("steps"), "distance_to_goal": r.get("distance_to_goal"),
            "path_length": r.get("path_length"), "geodesic_distance": r.get("geodesic_distance"),
            "goal_source": rep.get("goal_source"),
            "goal_localization_error_m": err.get("position_m") if isinstance(err, dict) else None,
            "seconds": r.get("seconds"), "error": r.get("error")}


def _load_results(p: Path, agent: Optional[str]) -> dict:
    try:
        res = json.loads(p.read_text())
    except ValueError as e:
        raise ConfigError(f"unreadable JSON ({e})", str(p), "results.json of `iglnav navigate`") from None
    if not isinstance(res, dict) or "summary" not in res or "episodes" not in res:
        raise ConfigError("no 'summary' and 'episodes'", str(p), "results.json of `iglnav navigate`")
    s, cfg = res["summary"], res.get("config") or {}
    a = agent or s.get("agent") or cfg.get("agent")
    if cfg.get("agent_pose", "gt") not in (None, "gt"):
        a = f"{a}@pose-{cfg['agent_pose']}"
    file = Path(cfg.get("episodes_file") or p.parent.name).name.split(".")[0]
    protocol = s.get("protocol") or _protocol_of(file)
    rows = [row_from_results(r, a, file, protocol) for r in res["episodes"]]
    return {"path": str(p), "kind": "results.json", "agent": a, "file": file, "rows": rows,
            "provenance": _read_provenance(p, res.get("provenance"))}


def _load_summary(p: Path, agent: Optional[str]) -> dict:
    try:
        s = json.loads(p.read_text())
    except ValueError as e:
        raise ConfigError(f"unreadable JSON ({e})", str(p), "summary.json of `iglnav navigate`") from None
    if not isinstance(s, dict) or "success_rate" not in s:
        raise ConfigError("no 'success_rate'", str(p), "summary.json of `iglnav navigate`")
    return {"path": str(p), "kind": "summary.json", "agent": agent or s.get("agent"), "file": p.parent.name,
            "rows": [], "summary": s, "provenance": _read_provenance(p)}


def _load_csv(p: Path, agent: Optional[str]) -> dict:
    with p.open(newline="") as fh:
        rows = [_row_from_csv(d, agent, f"{p}: line {i + 2}") for i, d in enumerate(csv.DictReader(fh))]
    if not rows:
        raise ConfigError("no rows", str(p), "a per-episode CSV with a header and one line per episode")
    return {"path": str(p), "kind": "csv", "agent": agent, "file": None, "rows": rows,
            "provenance": _read_provenance(p)}


def load_sources(specs: list) -> list:
    """Each spec ``PATH`` or ``AGENT=PATH`` (see the module docstring) -> a list of sources
    ``{path, kind, agent, file, rows, provenance[, summary]}``."""
    out = []
    for spec in specs:
        agent, _, path = spec.rpartition("=") if "=" in spec else (None, "", spec)
        p = Path(path)
        if p.is_dir():
            found = sorted(p.rglob("results.json"))
            if not found and (p / "summary.json").is_file():
                out.append(_load_summary(p / "summary.json", agent or None))
                continue
            if not found:
                raise ConfigError("no results.json under it", str(p),
                                  "an `iglnav navigate` or `iglnav benchmark` output folder")
            out += [_load_results(f, agent or None) for f in found]
        elif p.is_file() and p.suffix == ".csv":
            out.append(_load_csv(p, agent or None))
        elif p.is_file() and p.name.endswith("summary.json"):
            out.append(_load_summary(p, agent or None))
        elif p.is_file() and p.suffix == ".json":
            out.append(_load_results(p, agent or None))
        else:
            raise ConfigError("not found" if not p.exists() else "not a result file", str(p),
                              "a results.json / summary.json, a navigate or benchmark folder, or a per-episode CSV")
    return out


def _fmt(v, kind: str) -> str:
    if v is None:
        return "-"
    return {"sr": f"{100 * v:.1f}", "spl": f"{v:.3f}", "s": f"{v:.1f}", "n": f"{v:.0f}", "m": f"{v:.2f}"}[kind]


def _median(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def per_file(rows: list) -> list:
    """One dict per (agent, file): successes per difficulty, SR, SPL, median steps and seconds."""
    keys = sorted({(r["agent"], r["file"]) for r in rows})
    out = []
    for a, f in keys:
        sel = [r for r in rows if r["agent"] == a and r["file"] == f]
        by = {d: (sum(1 for r in sel if r["difficulty"] == d and r.get("success")),
                  sum(1 for r in sel if r["difficulty"] == d)) for d in ("easy", "medium", "hard")}
        out.append({"agent": a, "file": f, "episodes": len(sel), "by_difficulty": by,
                    "sr": sum(r.get("success") or 0 for r in sel) / len(sel),
                    "spl": sum(r.get("spl") or 0 for r in sel) / len(sel),
                    "median_steps": _median([r.get("steps") for r in sel]),
                    "median_seconds": _median([r.get("seconds") for r in sel]),
                    "errors": sum(1 for r in sel if r.get("error"))})
    return out


def pooled(rows: list) -> dict:
    """Per agent over all its free-view rows: SR, SPL, episodes, median seconds per episode / success / failure."""
    out = {}
    for a in sorted({r["agent"] for r in rows}):
        sel = [r for r in rows if r["agent"] == a and r["protocol"].startswith("freeview")]
        if not sel:
            continue
        out[a] = {"episodes": len(sel), "sr": sum(r.get("success") or 0 for r in sel) / len(sel),
                  "spl": sum(r.get("spl") or 0 for r in sel) / len(sel),
                  "median_seconds": _median([r.get("seconds") for r in sel]),
                  "median_seconds_success": _median([r.get("seconds") for r in sel if r.get("success")]),
                  "median_seconds_failure": _median([r.get("seconds") for r in sel if not r.get("success")]),
                  "median_steps": _median([r.get("steps") for r in sel])}
    return out


def report(sources: list, command: str = "") -> dict:
    """The tables of every row of ``sources``: ``{"tables", "per_file", "pooled", "summaries", "sources"}``."""
    from iglnav_geo.pipelines.benchmark import tables

    rows = [r for s in sources for r in s["rows"]]
    by_agent: dict = {}
    for r in rows:
        by_agent.setdefault(r["agent"], []).append(r)
    return {"tables": tables(by_agent), "per_file": per_file(rows), "pooled": pooled(rows),
            "summaries": [{"path": s["path"], "agent": s["agent"], **{k: s["summary"].get(k) for k in
                           ("protocol", "episodes", "success_rate", "spl", "distance_to_goal")}}
                          for s in sources if s["kind"] == "summary.json"],
            "sources": [{"path": s["path"], "kind": s["kind"], "episodes": len(s["rows"]),
                         "provenance": s["provenance"]} for s in sources],
            "rows": rows, "command": command}


def markdown(rep: dict) -> str:
    t = rep["tables"]
    L = ["# Benchmarks", "",
         "Generated from result files; do not edit by hand. Regenerate with:", "", "```bash",
         rep["command"] or "iglnav benchmark --report SOURCE... --out docs/benchmarks.md", "```", "", "## Sources", ""]
    for s in rep["sources"]:
        pv = s["provenance"]
        L.append(f"- `{s['path']}` ({s['kind']}, {s['episodes']} episodes)" +
                 ("" if not pv else ": " + "; ".join(f"{k} {pv[k]}" for k in _PROVENANCE_KEYS if k in pv)))
    fv = {a: v for a, v in t["freeview"].items() if any(v[f]["overall"]["episodes"] for f in ("narrow", "wide"))}
    if fv:
        L += ["", "## Free-view image-goal navigation (the paper's layout)", "",
              "NRNS motion (0.25 m / 15 deg), agent camera HFOV 120 deg, at most 500 steps, success = ending within "
              "1 m of the goal in the ground plane, no STOP needed. Goal photos from free cameras: HFOV 50-75 deg "
              "(narrow) or 75-100 deg (wide). SR in %, SPL in [0, 1]; an episode that raised counts as a failure.", "",
              "| agent | FOV | Easy SR | Easy SPL | Medium SR | Medium SPL | Hard SR | Hard SPL | Overall SR | "
              "Overall SPL | episodes |", "|---|---|" + "---:|" * 9]
        for a, v in fv.items():
            for fov in ("narrow", "wide"):
                c = v[fov]
                if c["overall"]["episodes"]:
                    L.append(f"| {a} | {fov} | " + " | ".join(
                        f"{_fmt(c[d]['sr'], 'sr')} | {_fmt(c[d]['spl'], 'spl')}"
                        for d in ("easy", "medium", "hard", "overall")) + f" | {c['overall']['episodes']} |")
    hb = {a: v for a, v in t["habitat"].items() if v["overall"]["episodes"]}
    if hb:
        L += ["", "## Habitat ImageNav", "", "0.25 m / 10 deg, 256x256 HFOV 90 agent and goal camera, at most 1000 "
              "steps, STOP required, success within 1 m geodesic.", "",
              "| agent | Easy SR | Easy SPL | Medium SR | Medium SPL | Hard SR | Hard SPL | Overall SR | "
              "Overall SPL | episodes |", "|---|" + "---:|" * 9]
        for a, v in hb.items():
            L.append(f"| {a} | " + " | ".join(f"{_fmt(v[d]['sr'], 'sr')} | {_fmt(v[d]['spl'], 'spl')}"
                                              for d in ("easy", "medium", "hard", "overall"))
                     + f" | {v['overall']['episodes']} |")
    if rep["pooled"]:
        L += ["", "## Free-view, pooled per agent", "",
              "| agent | episodes | SR % | SPL | median s / episode | median s / success | median s / failure | "
              "median steps |", "|---|" + "---:|" * 7]
        for a, c in rep["pooled"].items():
            L.append(f"| {a} | {c['episodes']} | {_fmt(c['sr'], 'sr')} | {_fmt(c['spl'], 'spl')} | "
                     f"{_fmt(c['median_seconds'], 's')} | {_fmt(c['median_seconds_success'], 's')} | "
                     f"{_fmt(c['median_seconds_failure'], 's')} | {_fmt(c['median_steps'], 'n')} |")
    if rep["per_file"]:
        L += ["", "## Per episode file", "", "Successes of episodes per difficulty (easy / medium / hard).", "",
              "| agent | file | easy | medium | hard | SR % | SPL | median steps | median s | errors |",
              "|---|---|---|---|---|---:|---:|---:|---:|---:|"]
        for c in rep["per_file"]:
            by = " | ".join("-" if n == 0 else f"{k} of {n}" for k, n in
                            (c["by_difficulty"][d] for d in ("easy", "medium", "hard")))
            L.append(f"| {c['agent']} | `{c['file']}` | {by} | {_fmt(c['sr'], 'sr')} | {_fmt(c['spl'], 'spl')} | "
                     f"{_fmt(c['median_steps'], 'n')} | {_fmt(c['median_seconds'], 's')} | {c['errors']} |")
    if rep["summaries"]:
        L += ["", "## Runs given by their summary only", "", "| source | agent | protocol | episodes | SR % | SPL | "
              "final distance m |", "|---|---|---|---:|---:|---:|---:|"]
        for s in rep["summaries"]:
            L.append(f"| `{s['path']}` | {s['agent']} | {s['protocol']} | {s['episodes']} | "
                     f"{_fmt(s['success_rate'], 'sr')} | {_fmt(s['spl'], 'spl')} | "
                     f"{_fmt(s['distance_to_goal'], 'm')} |")
    return "\n".join(L) + "\n"


def _csv_value(v, digits: int):
    if v is None:
        return ""
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return int(v) if digits == 0 else f"{v:.{digits}f}"
    return v


def write_csv(rows: list, path: Path) -> None:
    """The per-episode CSV (:data:`CSV_COLUMNS`), rows in (agent, file, episode) order."""
    from iglnav_geo.io_utils import atomic_write_text

    def key(r):
        e = r["episode_id"]
        return r["agent"], r["file"], (int(e) if e.isdigit() else 0, e)

    lines = []
    for r in sorted(rows, key=key):
        lines.append([r["agent"], r["file"], r["episode_id"], r["difficulty"], r.get("fov_split") or "",
                      _csv_value(r.get("success"), 0), _csv_value(r.get("spl"), 4), _csv_value(r.get("steps"), 0),
                      _csv_value(r.get("distance_to_goal"), 3), _csv_value(r.get("path_length"), 3),
                      _csv_value(r.get("geodesic_distance"), 3), r.get("goal_source") or "",
                      _csv_value(r.get("goal_localization_error_m"), 4), _csv_value(r.get("seconds"), 1)])
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    w.writerows(lines)
    atomic_write_text(path, buf.getvalue())


def run(specs: list, out_md: str, out_csv: Optional[str] = None, command: str = "") -> dict:
    """Read ``specs`` (:func:`load_sources`), write ``out_md`` and, if given, ``out_csv`` (with its provenance side
    file when any source has provenance). Returns the report (:func:`report`)."""
    from iglnav_geo.io_utils import atomic_write_json, atomic_write_text

    if not specs:
        raise ConfigError("no sources", "--report", "result files or folders to read")
    sources = load_sources(specs)
    rep = report(sources, command)
    if out_csv:
        provs = [s["provenance"] for s in sources if s["provenance"]]
        merged = {k: " / ".join(dict.fromkeys(str(p[k]) for p in provs if k in p)) for k in _PROVENANCE_KEYS}
        merged = {k: v for k, v in merged.items() if v}
        rows = rep["rows"]
        if not rows:
            raise ConfigError("no per-episode rows in the sources", "--csv", "results.json or CSV sources")
        Path(out_csv).parent.mkdir(parents=True, exist_ok=True)
        write_csv(rows, Path(out_csv))
        if merged:
            atomic_write_json(_provenance_path(Path(out_csv)), merged)
    Path(out_md).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_md, markdown(rep))
    return rep

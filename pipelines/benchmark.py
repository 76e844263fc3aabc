"""``iglnav benchmark``: every agent on one regenerable free-view benchmark, plus the Habitat ImageNav protocol.

Steps:
  1. episodes: for every scene (procedural apartments ``builtin:apartment-{11,12,13}`` and the Replica office0 mesh
     when given) and every protocol (``freeview-narrow``, ``freeview-wide``; ``habitat`` for the second table),
     ``iglnav episodes SCENE --protocol P --n N --seed S`` with ``S = 1000 + 10 * scene index + protocol index``
     (the seeds are written to ``DIR/benchmark.json`` so anyone can regenerate the files);
  2. each agent over each episode file through :func:`iglnav_geo.pipelines.navigate_eval.evaluate` (same workers,
     same engine, ``--resume`` honoured per file) into ``DIR/runs/AGENT/FILE/``;
  3. tables: the paper's layout (rows = agents; Easy / Medium / Hard / Overall x SR / SPL for the narrow and the
     wide FOV), the Habitat table, and per scene source, as ``DIR/benchmark.json`` and ``DIR/benchmark.md``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

from iglnav_geo.errors import ConfigError

SCENES = ("builtin:apartment-11", "builtin:apartment-12", "builtin:apartment-13")
FREEVIEW = ("freeview-narrow", "freeview-wide")
AGENTS = ("igl", "frontier", "match-only", "oracle")


def _slug(scene: str) -> str:
    return scene.replace("builtin:", "").replace("/", "_") if scene.startswith("builtin:") else Path(scene).stem


def plan(scenes: list, n_per: int, habitat_n: int) -> list[dict]:
    out = []
    for si, sc in enumerate(scenes):
        for pi, pr in enumerate(FREEVIEW + (("habitat",) if habitat_n > 0 else ())):
            out.append({"scene": sc, "protocol": pr, "n": habitat_n if pr == "habitat" else n_per,
                        "seed": 1000 + 10 * si + pi, "file": f"{_slug(sc)}_{pr}.json.gz"})
    return out


def _cell(rows: list, key: str, val) -> dict:
    # an episode that raised counts as a failure (it did not reach the goal); how many did is reported beside
    sel = [r for r in rows if val is None or r.get(key) == val]
    if not sel:
        return {"episodes": 0, "sr": None, "spl": None, "errors": 0}
    ok = [r for r in sel if r.get("error") is None]
    return {"episodes": len(sel), "sr": sum(r["success"] for r in ok) / len(sel),
            "spl": sum(r["spl"] for r in ok) / len(sel), "errors": len(sel) - len(ok)}


def tables(rows_by_agent: dict) -> dict:
    """``{"freeview": {agent: {narrow|wide: {easy|medium|hard|overall: {sr, spl, episodes}}}}, "habitat": {...},
    "by_scene_source": {agent: {source: {...}}}}``."""
    out = {"freeview": {}, "habitat": {}, "by_scene_source": {}}
    for agent, rows in rows_by_agent.items():
        fv = [r for r in rows if r.get("protocol") in FREEVIEW]
        out["freeview"][agent] = {
            fov: {d: _cell([r for r in fv if r.get("fov_split") == fov], "difficulty", None if d == "overall" else d)
                  for d in ("easy", "medium", "hard", "overall")} for fov in ("narrow", "wide")}
        hb = [r for r in rows if r.get("protocol") == "habitat"]
        out["habitat"][agent] = {d: _cell(hb, "difficulty", None if d == "overall" else d)
                                 for d in ("easy", "medium", "hard", "overall")}
        out["by_scene_source"][agent] = {src: _cell(fv, "scene_source", src)
                                         for src in sorted({r.get("scene_source") for r in fv if r.get("scene_source")})}
    return out


def markdown(t: dict, meta: dict) -> str:
    def f(c, k):
        v = c[k]
        return "-" if v is None else (f"{100 * v:.1f}" if k == "sr" else f"{v:.2f}")

    L = [f"# Benchmark ({meta['episodes_freeview']} free-view episodes, {meta['episodes_habitat']} Habitat ImageNav; "
         f"agent_pose {meta['agent_pose']})", "",
         "Free-view protocol (NRNS motion: 0.25 m / 15 deg, HFOV 120 deg agent, 500 steps, success within 1 m "
         "Euclidean, no STOP needed). SR in %, SPL in [0, 1].", ""]
    head = "| agent | " + " | ".join(f"{fov} {d} SR | {fov} {d} SPL" for fov in ("narrow", "wide")
                                      for d in ("Easy", "Medium", "Hard", "Overall")) + " |"
    L += [head, "|---" * (1 + 16) + "|"]
    for agent, v in t["freeview"].items():
        L.append(f"| {agent} | " + " | ".join(f"{f(v[fov][d], 'sr')} | {f(v[fov][d], 'spl')}" for fov in
                                              ("narrow", "wide") for d in ("easy", "medium", "hard", "overall")) + " |")
    if any(v["overall"]["episodes"] for v in t["habitat"].values()):
        L += ["", "Habitat ImageNav (0.25 m / 10 deg, 256x256 HFOV 90, 1000 steps, STOP required, success within 1 m "
              "geodesic).", "", "| agent | Easy SR | Easy SPL | Medium SR | Medium SPL | Hard SR | Hard SPL | "
              "Overall SR | Overall SPL |", "|---" * 9 + "|"]
        for agent, v in t["habitat"].items():
            L.append(f"| {agent} | " + " | ".join(f"{f(v[d], 'sr')} | {f(v[d], 'spl')}"
                                                  for d in ("easy", "medium", "hard", "overall")) + " |")
    L += ["", "Free-view, per scene source:", "", "| agent | source | episodes | SR | SPL |", "|---|---|---:|---:|---:|"]
    for agent, v in t["by_scene_source"].items():
        for src, c in v.items():
            L.append(f"| {agent} | {src} | {c['episodes']} | {f(c, 'sr')} | {f(c, 'spl')} |")
    return "\n".join(L) + "\n"


def run(out_dir: str, agents=AGENTS, n_per: int = 12, habitat_n: int = 6, replica: Optional[str] = None,
        scenes=SCENES, workers: int = 1, ray_address: Optional[str] = None, resume: bool = False, seed: int = 0,
        agent_pose: str = "gt", limit: Optional[int] = None, progress: Optional[Callable] = None) -> dict:
    from iglnav_geo.io_utils import atomic_write_json, atomic_write_text
    from iglnav_geo.navigate.agents import agent_names
    from iglnav_geo.pipelines.episodes import generate
    from iglnav_geo.pipelines.navigate_eval import evaluate

    if agent_pose not in ("gt", "none"):
        raise ConfigError(f"agent_pose '{agent_pose}'", "agent_pose",
                          "gt (the simulator's camera pose) or none (igl / frontier track themselves)")
    if agent_pose == "none" and set(agents) - {"igl", "frontier", "explore"}:
        raise ConfigError(f"agents {sorted(set(agents) - {'igl', 'frontier', 'explore'})} need posed frames",
                          "agents", "igl, frontier or explore with agent_pose none")
    for a in agents:
        if a not in agent_names():
            raise ConfigError(f"unknown agent '{a}'", "agents", f"names from {', '.join(agent_names())}")
    scenes = list(scenes) + ([str(Path(replica).resolve())] if replica else [])
    if replica and not Path(replica).is_file():
        raise ConfigError("Replica mesh not found", str(replica), "a mesh file such as office0_mesh.ply")
    out = Path(out_dir)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    files = plan(scenes, n_per, habitat_n)
    for f in files:
        p = out / "episodes" / f["file"]
        if not p.exists():
            f["generated"] = generate(f["scene"], f["protocol"], f["n"], f["seed"], str(p))
    rows_by_agent: dict = {a: [] for a in agents}
    for f in files:  # file by file, every agent on it: a benchmark cut short still compares like with like
        for a in agents:
            res = evaluate(str(out / "episodes" / f["file"]), a, str(out / "runs" / a / f["file"].split(".")[0]),
                           workers=workers, ray_address=ray_address, resume=resume, seed=seed, limit=limit,
                           progress=progress, agent_pose=agent_pose)
            rows_by_agent[a] += [dict(r, protocol=f["protocol"]) for r in res["episodes"]]
    t = tables(rows_by_agent)
    some = next(iter(rows_by_agent.values()), [])
    meta = {"agents": list(agents), "scenes": scenes, "files": [{k: v for k, v in f.items() if k != "generated"}
                                                                  for f in files],
            "episodes_freeview": sum(1 for r in some if r["protocol"] in FREEVIEW),
            "episodes_habitat": sum(1 for r in some if r["protocol"] == "habitat"), "agent_pose": agent_pose,
            "seed": seed, "regenerate": [f"iglnav episodes {f['scene']} --protocol {f['protocol']} --n {f['n']} "
                                         f"--seed {f['seed']} --out {f['file']}" for f in files]}
    result = {"meta": meta, "tables": t,
              "errors": {a: sum(1 for r in rows if r.get("error")) for a, rows in rows_by_agent.items()}}
    atomic_write_json(out / "benchmark.json", result)
    atomic_write_text(out / "benchmark.md", markdown(t, meta))
    return result

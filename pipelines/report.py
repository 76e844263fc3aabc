"""Self-contained HTML reports: one file, images embedded as base64 PNG, no scripts, no external assets.

A report is a title plus a list of sections; each section holds images (with captions), key-value tables and
free text. Used by ``iglnav demo`` (``runs/demo/report.html``) and by any pipeline that wants a page a person can
open in a browser. Written atomically (temporary name, then rename).

    >>> rep = Report("Demo")
    >>> rep.section("Goal").image(goal_rgb, "goal photo").table({"SR": 1.0})
    >>> rep.write("runs/demo/report.html")
"""
from __future__ import annotations

import base64
import html
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:24px auto;max-width:1440px;color:#222;
padding:0 12px}
h1{font-size:1.6em;margin-bottom:0.2em} h2{font-size:1.2em;border-bottom:1px solid #ddd;padding-bottom:4px}
.sub{color:#666;margin-top:0} figure{display:inline-block;margin:6px 12px 12px 0;vertical-align:top}
figure img{max-width:560px;border:1px solid #ccc;image-rendering:auto} figcaption{font-size:0.85em;color:#555}
figure.wide{display:block;margin-right:0} figure.wide img{max-width:100%;height:auto}
figure.small{max-width:424px} figure.small img{max-width:420px;height:auto} p.summary{font-size:1.02em;margin:4px 0}
table{border-collapse:collapse;margin:6px 0 12px 0;font-size:0.92em}
td,th{border:1px solid #ddd;padding:3px 10px;text-align:left} th{background:#f4f4f4}
td.num{text-align:right;font-variant-numeric:tabular-nums} p.note{color:#555;font-size:0.92em}
"""


def png_bytes(rgb: np.ndarray) -> bytes:
    """Encode ``(H, W, 3)`` uint8 RGB (or ``(H, W)`` grey) as PNG bytes."""
    import cv2

    a = np.asarray(rgb)
    if a.dtype != np.uint8:
        raise ValueError(f"report images are uint8, got {a.dtype}")
    if a.ndim == 3:
        a = np.ascontiguousarray(a[..., ::-1])
    ok, buf = cv2.imencode(".png", a)
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def _fmt(v: Any) -> tuple[str, bool]:
    """(text, is_number) for a table cell: floats to 4 significant digits, None as a dash."""
    if v is None:
        return "-", False
    if isinstance(v, bool):
        return ("yes" if v else "no"), False
    if isinstance(v, (int, np.integer)):
        return f"{int(v):,}", True
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if not math.isfinite(f):
            return str(f), True
        return (f"{f:.4g}" if abs(f) >= 1e-3 or f == 0 else f"{f:.3e}"), True
    if isinstance(v, (list, tuple)) and all(isinstance(x, (int, float, np.number)) for x in v) and len(v) <= 6:
        return ", ".join(_fmt(x)[0] for x in v), True
    return str(v), False


# units of the keys the project's results use (the suffix rules below cover the rest)
_KEY_LABELS = {
    "spl": "SPL (success weighted by path length)", "success": "success", "steps": "steps",
    "distance_to_goal": "distance to goal (m)", "geodesic_distance": "geodesic distance, start to goal (m)",
    "path_length": "path length (m)", "success_rate": "success rate", "soft_spl": "soft SPL",
    "success_distance_m": "success distance (m)", "goal_view_coverage": "goal view coverage (fraction)",
    "goal_view_psnr_db": "goal view PSNR (dB)", "gaussians": "Gaussians", "frames_integrated": "frames integrated",
    "goal_error_xy_m": "goal error in the ground plane (m)", "goal_error_rotation_deg": "goal error, rotation (deg)",
    "goal_error_position_m": "goal error, position (m)", "goal_error_z_m": "goal error, height (m)",
    "fov_split": "field of view split", "agent_pose": "agent pose source", "stop_required": "stop required",
    "episodes": "episodes", "collisions": "collisions", "mean_steps": "mean steps",
}
_UNIT_SUFFIXES = (("_cm", "cm"), ("_mm", "mm"), ("_m", "m"), ("_s", "s"), ("_deg", "deg"), ("_db", "dB"),
                  ("_px", "px"), ("_mb", "MB"), ("_ms", "ms"))


def pretty_key(key: str) -> str:
    """A table key as a person reads it: ``distance_to_goal`` -> ``distance to goal (m)``, ``psnr_db`` ->
    ``psnr (dB)``; the project's usual keys from a fixed list, others by their unit suffix."""
    k = str(key)
    if k in _KEY_LABELS:
        return _KEY_LABELS[k]
    for suffix, unit in _UNIT_SUFFIXES:
        if k.endswith(suffix) and len(k) > len(suffix):
            return f"{k[: -len(suffix)].replace('_', ' ')} ({unit})"
    return k.replace("_", " ")


@dataclass
class Section:
    title: str
    parts: list[str] = field(default_factory=list)

    def image(self, rgb: np.ndarray, caption: str = "", alt: Optional[str] = None, size: str = "") -> "Section":
        """An embedded image at its own width, at most 560 px; ``size`` "wide": up to the page's width (a picture
        with a legend in it), "small": at most 420 px (a row of snapshots)."""
        data = base64.b64encode(png_bytes(rgb)).decode("ascii")
        cap = html.escape(caption)
        cls = f' class="{size}"' if size in ("wide", "small") else ""
        self.parts.append(f'<figure{cls}><img src="data:image/png;base64,{data}" alt="{html.escape(alt or caption)}" '
                          f'width="{np.asarray(rgb).shape[1]}"><figcaption>{cap}</figcaption></figure>')
        return self

    def table(self, rows: Union[Mapping[str, Any], Sequence[Mapping[str, Any]]],
              columns: Optional[Sequence[str]] = None, cls: str = "metrics", pretty: bool = True) -> "Section":
        """A key-value table from a mapping, or a table with a header from a list of mappings. ``pretty``: keys
        and column names shown by :func:`pretty_key` (words and units)."""
        name = pretty_key if pretty else str
        if isinstance(rows, Mapping):
            body = "".join(
                f"<tr><th>{html.escape(name(k))}</th><td class=\"{'num' if n else ''}\">{html.escape(t)}</td></tr>"
                for k, (t, n) in ((k, _fmt(v)) for k, v in rows.items()))
            self.parts.append(f'<table class="{cls}">{body}</table>')
            return self
        rows = list(rows)
        cols = list(columns) if columns is not None else list(dict.fromkeys(k for r in rows for k in r))
        head = "".join(f"<th>{html.escape(name(c))}</th>" for c in cols)
        lines = []
        for r in rows:
            cells = []
            for c in cols:
                t, n = _fmt(r.get(c))
                cells.append(f"<td class=\"{'num' if n else ''}\">{html.escape(t)}</td>")
            lines.append("<tr>" + "".join(cells) + "</tr>")
        self.parts.append(f'<table class="{cls}"><tr>{head}</tr>{"".join(lines)}</table>')
        return self

    def text(self, text: str, note: bool = False, cls: str = "") -> "Section":
        self.parts.append(f'<p class="{cls or ("note" if note else "")}">{html.escape(text)}</p>')
        return self

    def render(self) -> str:
        return f"<section><h2>{html.escape(self.title)}</h2>{''.join(self.parts)}</section>"


@dataclass
class Report:
    title: str
    subtitle: str = ""
    sections: list[Section] = field(default_factory=list)

    def section(self, title: str) -> Section:
        s = Section(title)
        self.sections.append(s)
        return s

    def render(self) -> str:
        sub = f'<p class="sub">{html.escape(self.subtitle)}</p>' if self.subtitle else ""
        body = "".join(s.render() for s in self.sections)
        return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(self.title)}'
                f'</title><meta name="viewport" content="width=device-width, initial-scale=1">'
                f'<style>{_CSS}</style></head><body><h1>{html.escape(self.title)}</h1>{sub}{body}</body></html>\n')

    def write(self, path: Union[str, Path]) -> Path:
        from iglnav_geo.io_utils import atomic_write_text

        atomic_write_text(path, self.render())
        return Path(path)

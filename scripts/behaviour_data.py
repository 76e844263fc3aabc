"""The recorded "before" runs that scripts/compare_behaviour.py and scripts/compare_fine.py compare against.

``scripts/behaviour/recorded.tar.gz`` holds what commit c4f5fe6 gave: the episode files ``a12n`` / ``a13w`` /
``r0n`` with ``cap150.json``, the ``iglnav navigate`` runs under ``before/AGENT-NAME/`` (results, per-episode step
logs; no pictures), and the ``eval-localization --stage fine`` results ``fine_before*.json``. :func:`recorded`
unpacks it once into ``runs/behaviour_recorded/`` and returns that folder.
"""
from __future__ import annotations

import tarfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ARCHIVE = ROOT / "scripts" / "behaviour" / "recorded.tar.gz"


def recorded() -> Path:
    dest = ROOT / "runs" / "behaviour_recorded"
    if not (dest / "before").is_dir():
        dest.mkdir(parents=True, exist_ok=True)
        with tarfile.open(ARCHIVE) as t:
            t.extractall(dest, filter="data")
    return dest

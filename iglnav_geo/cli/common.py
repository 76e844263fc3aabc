"""Helpers shared by CLI commands: output of results, slices, progress bars."""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Iterable, Optional


def parse_slice(text: Optional[str], option: str = "--frames") -> slice:
    """``START:STOP:STEP`` -> ``slice`` (:func:`iglnav_geo.data.selection.parse_slice`; errors name ``option``)."""
    from iglnav_geo.data.selection import parse_slice as parse

    return parse(text, option)


def print_json(obj: Any) -> None:
    from iglnav_geo.io_utils import json_default

    sys.stdout.write(json.dumps(obj, indent=2, default=json_default) + "\n")


def echo(msg: str = "") -> None:
    """Human-readable summary line (stderr is reserved for errors and progress)."""
    sys.stdout.write(msg + "\n")


def progress(iterable: Iterable, total: Optional[int] = None, desc: str = "", disable: Optional[bool] = None):
    """A tqdm progress bar on stderr; off when stderr is not a terminal unless IGLNAV_PROGRESS=1."""
    import os

    from tqdm import tqdm

    if disable is None:
        disable = not (sys.stderr.isatty() or os.environ.get("IGLNAV_PROGRESS") == "1")
    return tqdm(iterable, total=total, desc=desc, disable=disable, file=sys.stderr, dynamic_ncols=True)


def require_file(path: Path, what: str, expected: str) -> Path:
    from iglnav_geo.errors import DataError

    path = Path(path)
    if not path.exists():
        raise DataError(f"{what} not found", str(path), expected)
    return path

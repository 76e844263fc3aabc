"""Helpers shared by CLI commands: output of results, slices, progress bars."""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Iterable, Optional, Sequence

from iglnav_geo.errors import ConfigError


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


_QUIET = False

QUIET_HELP = "no progress bars (they are also off when stderr is not a terminal)"
CONFIG_HELP = ("YAML or JSON file of config fields (any subset; a saved config.json works), merged over the "
               "defaults; options given on the command line win")


def set_quiet(quiet: bool) -> None:
    """``--quiet``: every progress bar of this command stays off."""
    global _QUIET
    _QUIET = bool(quiet)


def progress(iterable: Iterable, total: Optional[int] = None, desc: str = "", disable: Optional[bool] = None):
    """A tqdm progress bar on stderr; off with ``--quiet``, and when stderr is not a terminal unless
    IGLNAV_PROGRESS=1."""
    import os

    from tqdm import tqdm

    if _QUIET:
        disable = True
    if disable is None:
        disable = not (sys.stderr.isatty() or os.environ.get("IGLNAV_PROGRESS") == "1")
    return tqdm(iterable, total=total, desc=desc, disable=disable, file=sys.stderr, dynamic_ncols=True)


def given(ctx, name: str) -> bool:
    """Whether option ``name`` (the function argument's name) was set on the command line (not its default)."""
    src = ctx.get_parameter_source(name) if ctx is not None else None
    return src is not None and getattr(src, "name", "") not in ("DEFAULT", "DEFAULT_MAP")


def load_config(path: Optional[str], cls, base=None, provenance: tuple = ()):
    """``--config FILE``: the file's fields merged over ``base`` (default: ``cls()``), typed and validated; None
    without a file. Errors name the key and the file."""
    if not path:
        return None
    from iglnav_geo.config import load_config_file

    return load_config_file(path, cls, base, provenance)


def check_rerun_path(path: Optional[str], option: str = "--rerun") -> Optional[str]:
    """``--rerun FILE.rrd``: refused before any work when its folder does not exist or it is not an ``.rrd``."""
    if path is None:
        return None
    from iglnav_geo.rerun_log import check_rrd_path

    return str(check_rrd_path(path, option))


def require_file(path: Path, what: str, expected: str) -> Path:
    from iglnav_geo.errors import DataError

    path = Path(path)
    if not path.exists():
        raise DataError(f"{what} not found", str(path), expected)
    return path


def check_out_dir(path, option: str = "--out") -> Path:
    """Refuse an output folder before any work: it must be a folder or a new name whose parents are folders.
    Nothing is created here (a command that fails later leaves no empty folder behind)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError("output folder is an existing file", f"{option} {p}", "a folder or a new name")
    import os

    for parent in (p, *p.parents):
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(f"output folder's parent {parent} is a file", f"{option} {p}",
                                  "a path under a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise ConfigError(f"folder {parent} is not writable", f"{option} {p}",
                                  "an output path under a folder this user may write to")
            break
    return p


def check_out_file(path, option: str = "--out", suffixes: Optional[Sequence[str]] = None) -> Path:
    """Refuse an output file name before any work: an existing folder, a parent that is a file, a wrong suffix."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError("output is an existing folder", f"{option} {p}", "a file name")
    if suffixes and not any(str(p).lower().endswith(s) for s in suffixes):
        raise ConfigError(f"output '{p}' has the wrong suffix", option, f"a {' or '.join(suffixes)} file name")
    check_out_dir(p.parent, option)
    return p


def _fmt_value(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        if len(v) <= 6 and all(isinstance(x, (int, float, str)) for x in v):
            return ", ".join(_fmt_value(x) for x in v)
        return f"{len(v)} values (see --json)"
    return "-" if v is None else str(v)


def echo_table(d: dict, indent: str = "") -> None:
    """A nested JSON-able dict as aligned ``name  value`` rows; a sub-dict of dicts (e.g. per scene) becomes a
    table with one row per entry and one column per key."""
    width = max((len(str(k)) for k in d), default=0)
    for k, v in d.items():
        if isinstance(v, dict) and v and all(isinstance(x, dict) for x in v.values()):
            cols = list(dict.fromkeys(c for row in v.values() for c in row))
            rows = [[str(name)] + [_fmt_value(row.get(c)) for c in cols] for name, row in v.items()]
            head = [str(k)] + [str(c) for c in cols]
            w = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
            for r in [head, *rows]:
                echo((f"{indent}" + "  ".join(c.ljust(w[i]) for i, c in enumerate(r))).rstrip())
        elif isinstance(v, dict):
            echo(f"{indent}{k}:")
            echo_table(v, indent + "  ")
        else:
            echo(f"{indent}{str(k).ljust(width)}  {_fmt_value(v)}")

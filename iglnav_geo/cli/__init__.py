"""``iglnav`` command-line entry point.

Errors from the project's exception tree become one line ``error: <what>, <where>, expected <...>`` and exit code 2;
only here are exceptions turned into messages and exit codes.
"""
from __future__ import annotations

import importlib
import pkgutil
import sys
from typing import Optional, Sequence

from iglnav_geo.cli.app import app

_LOADED = False


def _load_commands() -> None:
    global _LOADED
    if _LOADED:
        return
    for mod in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if mod.name.startswith("cmd_"):
            importlib.import_module(f"{__name__}.{mod.name}")
    _LOADED = True


def main(argv: Optional[Sequence[str]] = None) -> int:
    from iglnav_geo.errors import IglnavError

    Abort, Exit, UsageError = _click_exceptions()

    _load_commands()
    from iglnav_geo.cli.common import set_quiet

    set_quiet(False)  # --quiet holds for one command (main may run many in one process, as the tests do)
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        rv = app(args=args, prog_name="iglnav", standalone_mode=False)
    except IglnavError as e:
        sys.stderr.write(error_line(e, args) + "\n")
        return 2
    except UsageError as e:
        msg = e.format_message().replace("\n", " ").rstrip(".")
        cmd = e.ctx.command_path if e.ctx is not None else "iglnav"
        sys.stderr.write(f"error: {msg}, command line, expected the usage that '{cmd} --help' shows\n")
        return 2
    except Exit as e:
        if isinstance(e.__cause__, KeyboardInterrupt):  # typer turns Ctrl-C into Exit(130)
            sys.stderr.write(interrupted_message(args) + "\n")
        return e.exit_code
    except Abort as e:
        if isinstance(e.__cause__, (KeyboardInterrupt, EOFError)):
            sys.stderr.write(interrupted_message(args) + "\n")
        else:
            sys.stderr.write("aborted\n")
        return 130
    except KeyboardInterrupt:
        sys.stderr.write(interrupted_message(args) + "\n")
        return 130
    except (FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError, PermissionError) as e:
        sys.stderr.write(os_error_message(e) + "\n")
        return 2
    except OSError as e:
        if e.filename is None:  # not about a path the user named: a fault, with its traceback
            raise
        sys.stderr.write(os_error_message(e) + "\n")
        return 2
    if rv == 130:  # typer (not standalone) returns Ctrl-C as 130; no command returns a number itself
        sys.stderr.write(interrupted_message(args) + "\n")
    return rv if isinstance(rv, int) else 0


def error_line(e, args: Sequence[str]) -> str:
    """``error: what, where, expected ...[; try --flag VALUE]``. The library names options in its own terms
    (``Hint("frames")``); here the hint becomes the flag. When that flag was given on the command line, the hint
    is no help ("; try --frames" after --frames 100:200:2): the flag is named as the place instead."""
    if e.hint is None:
        return f"error: {e.message}"
    flag = f"--{e.hint.option.replace('_', '-')}"
    given = any(a == flag or a.startswith(flag + "=") for a in args)
    if e.hint.value or not given:
        return f"error: {e.message}; try {flag}" + (f" {e.hint.value}" if e.hint.value else "")
    where = flag if e.where in (None, e.hint.option) else e.where
    parts = [e.what, where] + ([f"expected {e.expected}"] if e.expected else [])
    return "error: " + ", ".join(str(x) for x in parts)


RESUMABLE = ("navigate", "benchmark")  # commands whose --resume continues an interrupted run in the same --out


def interrupted_message(args: Sequence[str]) -> str:
    """Ctrl-C: what to run next. A resumable command gets its own command line with --resume (finished episodes
    are kept); any other is started again (its outputs are written at the end, so none is half-written)."""
    import shlex

    args = list(args)
    cmd = next((a for a in args if not a.startswith("-")), "")
    if cmd in RESUMABLE:
        again = args if "--resume" in args else [*args, "--resume"]
        return f"interrupted; resume with: {shlex.join(['iglnav', *again])}"
    return f"interrupted; nothing was finished, start again with: {shlex.join(['iglnav', *args])}"


def os_error_message(e: OSError) -> str:
    """An operating-system error on a path the user named, as ``error: what, where, expected ...``."""
    expected = {FileNotFoundError: "an existing path", FileExistsError: "a path that does not exist yet",
                IsADirectoryError: "a file, not a folder", NotADirectoryError: "a path under a folder",
                PermissionError: "a path this user may read and write (e.g. under the current folder)"}
    exp = next((v for k, v in expected.items() if isinstance(e, k)), "a readable and writable path")
    where = _user_path(e.filename) if e.filename is not None else "a path"
    if getattr(e, "filename2", None):
        where = f"{where} -> {e.filename2}"
    return f"error: {e.strerror or type(e).__name__}, {where}, expected {exp}"


def _click_exceptions():
    """(Abort, Exit, UsageError) from the click that typer uses (recent typer vendors it as typer._click)."""
    from typer import Abort, Exit

    try:
        from typer._click.exceptions import UsageError
    except ImportError:  # older typer on the public click
        from click.exceptions import UsageError
    return Abort, Exit, UsageError


def run() -> None:  # console-script target
    sys.exit(main())


def _user_path(name) -> str:
    """The path the user named for an atomic writer's temporary file (``DIR/.STEM.XXXXXXXX.tmpSUFFIX``)."""
    import re
    from pathlib import Path

    p = Path(str(name))
    m = re.fullmatch(r"\.(.+)\.[A-Za-z0-9_]{6,12}\.tmp(\.[^.]+)?", p.name)
    return str(p.with_name(m.group(1) + (m.group(2) or ""))) if m else str(p)

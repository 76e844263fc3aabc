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
        hint = ""
        if e.hint is not None:  # the library names the option; here it becomes the flag
            hint = f"; try --{e.hint.option.replace('_', '-')}" + (f" {e.hint.value}" if e.hint.value else "")
        sys.stderr.write(f"error: {e.message}{hint}\n")
        return 2
    except UsageError as e:
        msg = e.format_message().replace("\n", " ").rstrip(".")
        cmd = e.ctx.command_path if e.ctx is not None else "iglnav"
        sys.stderr.write(f"error: {msg}, command line, see '{cmd} --help'\n")
        return 2
    except Exit as e:
        return e.exit_code
    except Abort:
        sys.stderr.write("aborted\n")
        return 130
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 130
    except (FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError, PermissionError) as e:
        sys.stderr.write(f"error: {e.strerror or e}, {e.filename}, an existing readable path\n")
        return 2
    return rv if isinstance(rv, int) else 0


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

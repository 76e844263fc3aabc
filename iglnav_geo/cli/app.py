"""The typer application object. Command modules in this package register themselves on ``app``.

Every module ``iglnav_geo/cli/cmd_*.py`` is imported by :func:`iglnav_geo.cli.main` and adds its commands with
``@app.command()``. Keep heavy imports inside the command functions so ``iglnav --help`` stays fast.
"""
from __future__ import annotations

import typer

app = typer.Typer(
    name="iglnav",
    help="Image-goal navigation on an incremental 3D Gaussian map (IGL-Nav, classical-geometry variant).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


@app.callback()
def _root() -> None:
    """Image-goal navigation on an incremental 3D Gaussian map. Run `iglnav COMMAND --help` for examples."""

"""The typer application object. Command modules in this package register themselves on ``app``.

Every module ``iglnav_geo/cli/cmd_*.py`` is imported by :func:`iglnav_geo.cli.main` and adds its commands with
``@app.command()``. Keep heavy imports inside the command functions so ``iglnav --help`` stays fast.
"""
from __future__ import annotations

import typer

app = typer.Typer(
    name="iglnav",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _print_version(value: bool) -> None:
    if value:
        from iglnav_geo import __version__

        typer.echo(f"iglnav {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                 help="print the version and exit"),
) -> None:
    """Image-goal navigation on an incremental 3D Gaussian map (IGL-Nav, classical-geometry variant).

    Run `iglnav COMMAND --help` for each command's options and example.

    Example: iglnav demo (the whole loop in a built-in apartment, report under runs/demo); or
    iglnav info ../shared/data/7scenes-redkitchen, then
    iglnav map ../shared/data/7scenes-redkitchen --frames 0:300:3 --out runs/m
    """

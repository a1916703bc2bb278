"""The ``catfree3d`` command line: a typer app whose commands live in ``catfree3d.commands``.

Errors: bad input and bad bundles print one line ``error: ...`` and exit 2; anything else prints one line
``internal error: ...`` and exits 1. No tracebacks (set CATFREE3D_DEBUG=1 to see them).
"""

from __future__ import annotations

import os
import sys

import typer

from catfree3d import __version__
from catfree3d.commands import bench, data, doctor, eval as eval_cmd, export, predict, synth, train
from catfree3d.errors import BundleError, InputError

app = typer.Typer(
    name="catfree3d",
    help="Category-agnostic 3D boxes from an image, 2D boxes, depth and intrinsics (CatFree3D).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"catfree3d {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """Category-agnostic 3D boxes from an image, 2D boxes, depth and intrinsics (CatFree3D)."""


for _module in (predict, data, synth, train, export, eval_cmd, bench, doctor):
    _module.register(app)


def main() -> None:
    """Console-script entry point: run the app and map errors to one line and an exit code."""
    try:
        app()  # usage errors: typer prints them and exits 2 itself
    except KeyboardInterrupt:
        sys.exit(130)
    except (InputError, BundleError) as exc:
        if os.environ.get("CATFREE3D_DEBUG"):
            raise
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    except ModuleNotFoundError as exc:
        from catfree3d.extras import missing_extra_message

        if os.environ.get("CATFREE3D_DEBUG"):
            raise
        message = missing_extra_message(exc, next((a for a in sys.argv[1:] if not a.startswith("-")), None))
        if message is None:
            print(f"internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
            sys.exit(1)
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)
    except Exception as exc:  # noqa: BLE001 - the last line of defence: one line, exit 1
        if os.environ.get("CATFREE3D_DEBUG"):
            raise
        print(f"internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        sys.exit(1)

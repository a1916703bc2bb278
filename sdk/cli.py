"""The ``catfree3d`` command line: a typer app whose commands live in ``catfree3d.commands``.

Errors: bad input, bad option values (Typer's usage errors, as one line) and bad bundles print one line
``error: ...`` and exit 2; anything else prints one line ``internal error: ...`` and exits 1. No tracebacks (set
CATFREE3D_DEBUG=1 to see them).
"""

from __future__ import annotations

import os
import sys

import typer

from catfree3d import __version__
from catfree3d.commands import annotate, bench, data, doctor, export, predict, synth, train
from catfree3d.commands import eval as eval_cmd
from catfree3d.errors import BundleError, InputError

#: The exceptions module of the click that typer runs on (its own copy in recent typer, click itself before).
_click_errors = sys.modules[typer.BadParameter.__module__]
#: click >= 8.2 raises this after printing the help of a command given no arguments.
_NoArgsIsHelp = getattr(_click_errors, "NoArgsIsHelpError", ())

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


for _module in (predict, data, synth, train, export, eval_cmd, bench, doctor, annotate):
    _module.register(app)


def main() -> None:
    """Console-script entry point: run the app and map errors to one line and an exit code."""
    try:
        code = app(standalone_mode=False)
    except _NoArgsIsHelp:
        sys.exit(2)  # the help has been printed
    except _click_errors.UsageError as exc:  # bad option values, unknown options: one line, not Typer's usage box
        command = exc.ctx.command_path.split(" ", 1)[1] if exc.ctx and " " in exc.ctx.command_path else None
        where = f"catfree3d {command} --help" if command else "catfree3d --help"
        print(f"error: {exc.format_message()} (see {where})", file=sys.stderr)
        sys.exit(2)
    except typer.Abort:
        sys.exit(130)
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
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        print(f"internal error: {type(exc).__name__}: {first}", file=sys.stderr)
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)

"""`catfree3d synth`: (being written)."""

import typer


def register(app: typer.Typer) -> None:
    """Add this module's command(s) to the app."""

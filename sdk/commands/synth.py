"""`catfree3d synth`: render a synthetic indoor, street or mixed set with exact 3D boxes, in Omni3D format."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import typer


@contextmanager
def _progress(total: int, description: str) -> Iterator:
    """A wrapper of an iterator that advances a rich progress bar on stderr (only when stderr is a TTY)."""
    if not sys.stderr.isatty():
        yield lambda it: it
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=Console(stderr=True)) as bar:
        task = bar.add_task(description, total=total)

        def wrap(it: Iterator) -> Iterator:
            for item in it:
                bar.advance(task)
                yield item

        yield wrap


def register(app: typer.Typer) -> None:
    """Add the ``synth`` command to the app."""

    @app.command("synth")
    def synth(
        out: Path = typer.Option(..., "--out", help="Output folder: <split>.json, images/, depth/."),
        images: int = typer.Option(100, "--images", help="Number of images."),
        seed: int = typer.Option(0, "--seed", help="Random seed (same seed and options -> identical files)."),
        size: int = typer.Option(384, "--size", help="Image width (= height for indoor) in pixels: the long side."),
        scene: str = typer.Option("indoor", "--scene", help="indoor (rooms, square images) | outdoor (streets, "
                                  "16:9 / 4:3 / 3:2 / KITTI 3.3:1 images) | mixed (55 % streets, 45 % dense rooms)."),
        split: str = typer.Option("train", "--split", help="train | val (seen categories + random objects) "
                                  "or test (seen + novel named categories)."),
        categories: str = typer.Option(None, "--categories", help="Comma-separated category names to draw "
                                       "(default: all of the split's)."),
        workers: int = typer.Option(1, "--workers", help="Worker processes (does not change the output)."),
    ) -> None:
        """Render synthetic indoor / street scenes with exact 3D box ground truth (Omni3D JSON + JPEG + depth PNG)."""
        from catfree3d.synth.writer import generate

        names = tuple(c.strip() for c in categories.split(",") if c.strip()) if categories else None
        with _progress(images, f"synth {split}") as wrap:
            path, n_obj = generate(out, images, seed=seed, size=size, split=split, categories=names, workers=workers,
                                   progress=wrap, scene=scene)
        summary = {"json": str(path), "images": images, "objects": n_obj, "split": split}
        typer.echo(json.dumps(summary if scene == "indoor" else {**summary, "scene": scene}))

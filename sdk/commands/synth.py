"""`catfree3d synth`: render a synthetic indoor, street or mixed set with exact 3D boxes, in Omni3D format."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import typer

from catfree3d.commands.progress import Bar, progress_bar


def _counting(bar: Bar) -> Callable[[Iterable], Iterator]:
    """A wrapper of the rendered images' iterator that moves ``bar`` on by one per image."""

    def wrap(items: Iterable) -> Iterator:
        for done, item in enumerate(items, 1):
            bar.update(done=done)
            yield item

    return wrap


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
        flat_share: float = typer.Option(0.0, "--flat-share", help="Share of the random objects squashed into "
                                         "flat panels, 2-8% as thick as they are large (boards, signs, pictures; "
                                         "in rooms hung on or standing against a wall). 0 keeps every other "
                                         "option's files as they were."),
    ) -> None:
        """Render synthetic indoor / street scenes with exact 3D box ground truth (Omni3D JSON + JPEG + depth PNG)."""
        from catfree3d.synth.writer import generate

        names = tuple(c.strip() for c in categories.split(",") if c.strip()) if categories else None
        with progress_bar(f"synth {split}", total=images) as bar:
            path, n_obj = generate(out, images, seed=seed, size=size, split=split, categories=names, workers=workers,
                                   progress=_counting(bar), scene=scene, flat_share=flat_share)
        summary = {"json": str(path), "images": images, "objects": n_obj, "split": split}
        typer.echo(json.dumps(summary if scene == "indoor" else {**summary, "scene": scene}))

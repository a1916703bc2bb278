"""`catfree3d export`: a training checkpoint -> a runtime bundle (three ONNX graphs, spec, manifest);
`catfree3d fit-confidence`: a bundle's confidence fitted anew on held-out data; `catfree3d soup`: fine-tunes'
weights averaged into one checkpoint; `catfree3d upgrade-bundle`: a format-4 bundle rewritten as format 5."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from catfree3d.commands.progress import progress_bar
from catfree3d.errors import InputError


def register(app: typer.Typer) -> None:
    """Add this module's command(s) to the app."""

    @app.command("export")
    def export_command(
        ckpt: Path = typer.Option(..., "--ckpt", help="Training checkpoint, e.g. runs/NAME/last.pt."),
        out: Path = typer.Option(..., "--out", help="Bundle folder to write (replaced only once every check passed)."),
        int8: bool = typer.Option(False, "--int8", help="Also write a static-QDQ int8 backbone variant."),
        calib: Path | None = typer.Option(None, "--calib", help="Omni3D-format JSON of in-domain calibration images "
                                                               "(required with --int8)."),
        calib_images: int = typer.Option(64, "--calib-images", min=1, help="How many calibration images to use."),
        confidence_data: Path | None = typer.Option(
            None, "--confidence-data", help="Omni3D-format JSON with 3D ground truth, held out of training (e.g. the "
                                            "val split): fits the confidence to the error on its objects."),
        confidence_images: int = typer.Option(200, "--confidence-images", min=1,
                                              help="How many --confidence-data images to fit on."),
    ) -> None:
        """Export the checkpoint's three graphs (backbone, prompt_encoder, denoise_step) with its spec and manifest,
        then check onnxruntime against torch at new shapes; prints a JSON report on stdout."""
        if int8 and calib is None:
            raise InputError("--int8 needs --calib DATA.json (in-domain images to calibrate on)")
        if calib is not None and not int8:
            raise InputError("--calib is only used with --int8")
        if calib is not None and not calib.is_file():
            raise InputError(f"{calib}: calibration data not found")
        if confidence_data is not None and not confidence_data.is_file():
            raise InputError(f"{confidence_data}: confidence data not found")
        if not ckpt.is_file():
            raise InputError(f"{ckpt}: checkpoint not found")

        from catfree3d.export.onnx_export import export_checkpoint

        with progress_bar("export") as bar:
            report = export_checkpoint(ckpt, out, calib=calib, calib_images=calib_images,
                                       confidence_data=confidence_data, confidence_images=confidence_images,
                                       progress=lambda message: bar.update(message))
        typer.echo(json.dumps(report, indent=2))

    @app.command("fit-confidence")
    def fit_confidence_command(
        bundle: Path = typer.Argument(..., help="Bundle folder whose confidence to fit (its graphs are kept)."),
        data: Path = typer.Option(..., "--data", help="Omni3D-format JSON with 3D ground truth, held out of "
                                                      "training (e.g. a val split of your own domain)."),
        out: Path = typer.Option(..., "--out", help="Bundle folder to write; may be BUNDLE itself (replaced only "
                                                    "once the fit succeeded)."),
        images: int = typer.Option(200, "--images", min=1, help="How many --data images to fit on."),
    ) -> None:
        """Fit the bundle's confidence (the weights of mu, the proposals' spread and the 2D box height) to the
        error on --data's objects and write the bundle with it; prints the fitted section as JSON on stdout."""
        if not data.is_file():
            raise InputError(f"{data}: confidence data not found")

        from catfree3d.export.confidence_fit import refit_bundle

        with progress_bar("fit-confidence") as bar:
            fitted = refit_bundle(bundle, out, data, images, progress=lambda message: bar.update(message))
        typer.echo(json.dumps(fitted, indent=2))

    @app.command("upgrade-bundle")
    def upgrade_bundle_command(
        bundle: Annotated[Path, typer.Argument(help="Bundle folder of spec format 4 (catfree3d 0.1 exports).")],
        out: Annotated[Path, typer.Option("--out", help="Bundle folder to write; may be BUNDLE itself (replaced "
                                                        "only once every check passed).")],
    ) -> None:
        """Rewrite a spec-format-4 bundle as format 5: its backbone graphs take the letterboxed uint8 image and
        normalise it themselves (the same features bit for bit, less numpy work per prediction); prints the
        manifest's upgrade record as JSON on stdout."""
        from catfree3d.export.bundle_upgrade import upgrade_bundle

        typer.echo(json.dumps(upgrade_bundle(bundle, out), indent=2))

    @app.command("soup")
    def soup_command(
        ckpts: Annotated[list[Path], typer.Argument(help="Two or more training checkpoints (runs/NAME/last.pt) of "
                                                         "fine-tunes from one start, or bundle folders (a bundle "
                                                         "stands for the checkpoint it was exported from).")],
        out: Annotated[Path, typer.Option("--out", help="Checkpoint file to write (a new file; then `catfree3d "
                                                        "export --ckpt OUT`).")],
    ) -> None:
        """Average the weights of fine-tunes from one start into one checkpoint (a model soup: same graphs, size
        and speed); prints its ingredients as JSON on stdout."""
        from catfree3d.export.soup import write_soup

        typer.echo(json.dumps(write_soup(ckpts, out), indent=2))

"""`catfree3d train`: train the CatFree3D head (diffusion or direct regression) on an Omni3D-format set.

Works unchanged under ``torchrun --nproc_per_node N`` (DDP, gloo on CPU). Heavy imports stay in the command body.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from catfree3d.errors import InputError

_OVERRIDES = ("max_train_images", "flip", "steps", "max_minutes", "objective", "seed", "threads", "cache_threads",
              "n_train", "images_per_step", "lr", "val_every", "cache", "init_from")


def register(app: typer.Typer) -> None:
    """Add ``train`` to the app."""

    @app.command("train")
    def train_command(
        data: Optional[Path] = typer.Option(None, "--data", help="Training annotations (Omni3D JSON); not needed "
                                                                 "with --resume."),
        out: Path = typer.Option(..., "--out", help="Run folder: config.json, log.jsonl, curves.png, last.pt."),
        val: Optional[Path] = typer.Option(None, "--val", help="Validation annotations (Omni3D JSON)."),
        config: Optional[Path] = typer.Option(None, "--config", help="JSON file of training options (and 'model')."),
        resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last.pt (its saved options; only --max-minutes, --threads apply)."),
        steps: Optional[int] = typer.Option(None, "--steps", help="Total optimiser steps (LR drops at 55%/75%)."),
        max_minutes: Optional[float] = typer.Option(None, "--max-minutes", help="Stop (and checkpoint) after M minutes."),
        objective: Optional[str] = typer.Option(None, "--objective", help="diffusion (the paper) | regress."),
        scale: Optional[float] = typer.Option(None, "--scale", help="Signal scale s of the box parameters."),
        d_model: Optional[int] = typer.Option(None, "--d-model", help="Width D of the head."),
        stages: Optional[int] = typer.Option(None, "--stages", help="Stages of the iterative head."),
        n_train: Optional[int] = typer.Option(None, "--n-train", help="Noisy copies per object (diffusion)."),
        images_per_step: Optional[int] = typer.Option(None, "--images-per-step", help="Images per step."),
        lr: Optional[float] = typer.Option(None, "--lr", help="AdamW learning rate."),
        seed: Optional[int] = typer.Option(None, "--seed", help="Seed of initialisation and data order."),
        threads: Optional[int] = typer.Option(None, "--threads", help="Torch CPU threads per process."),
        cache_threads: Optional[int] = typer.Option(None, "--cache-threads", help="Threads for feature caching."),
        cache: Optional[Path] = typer.Option(None, "--cache", help="Feature-cache folder (default <out>/cache)."),
        val_every: Optional[int] = typer.Option(None, "--val-every", help="Validate every N steps."),
        max_train_images: Optional[int] = typer.Option(None, "--max-train-images", help="Use the first N images."),
        flip: Optional[bool] = typer.Option(None, "--flip/--no-flip", help="Mirror augmentation (caches mirrored maps)."),
        init_from: Optional[Path] = typer.Option(None, "--init-from", help="Fine-tune: start from a bundle's (or checkpoint's) trained weights."),
    ) -> None:
        """Train on cached backbone features; prints the final metrics as JSON."""
        from catfree3d.export.config import TrainConfig
        from catfree3d.export.model import ModelConfig
        from catfree3d.export.train import CHECKPOINT, train

        if data is None and not (resume and (out / CHECKPOINT).exists()):
            raise InputError("--data is required (only --resume of a run in --out can do without it)")
        values: dict = {}
        if config is not None:
            try:
                values = json.loads(config.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError) as exc:
                raise InputError(f"{config}: not a readable JSON config ({exc})") from None
            if not isinstance(values, dict):
                raise InputError(f"{config}: the config must be a JSON object")
        given = dict(steps=steps, max_minutes=max_minutes, objective=objective, seed=seed, threads=threads,
                     cache_threads=cache_threads, n_train=n_train, images_per_step=images_per_step, lr=lr,
                     val_every=val_every, cache=str(cache) if cache else None, max_train_images=max_train_images,
                     flip=flip, init_from=str(init_from) if init_from else None)
        values.update({k: v for k, v in given.items() if v is not None and k in _OVERRIDES})
        model = dict(values.get("model", {}))
        for key, value in (("scale", scale), ("d_model", d_model), ("stages", stages)):
            if value is not None:
                model[key] = value
        values.update(data=str(data or ""), out=str(out), val=str(val) if val else None, model=model)
        tcfg = TrainConfig.from_dict(values, str(config or "options"))
        unknown = sorted(set(model) - set(ModelConfig().to_dict()))
        if unknown:
            raise InputError(f"{config or 'options'}: unknown model option(s): {', '.join(unknown)}")
        result = train(tcfg, resume=resume, say=lambda msg: typer.echo(msg, err=True))
        typer.echo(json.dumps(result))

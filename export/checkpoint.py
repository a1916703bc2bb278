"""Training checkpoint files: reading one (the raw dict, or the model in eval mode and what the bundle manifest
records of it) and writing one atomically."""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

import torch

from catfree3d.atomic import write_bytes_atomic
from catfree3d.export.model import CatFree3D
from catfree3d.runtime.bundle import sha256_file
from catfree3d.runtime.errors import InputError


def checkpoint_record(path: Path, checkpoint: dict[str, Any]) -> dict[str, Any]:
    """What the export needs of a checkpoint file: sha256, name, step, configs, metrics and the training-time
    contract (:mod:`catfree3d.export.contract`; None for a checkpoint from before it); ``soup``: the ingredients
    of a weight average (:mod:`catfree3d.export.soup`), None for a trained checkpoint."""
    return {"sha256": sha256_file(path), "file": path.name, "step": checkpoint.get("step"),
            "config": checkpoint.get("config"), "train_config": checkpoint.get("train_config"),
            "metrics": checkpoint.get("metrics"), "contract": checkpoint.get("contract"),
            "training_ranges": checkpoint.get("training_ranges"), "soup": checkpoint.get("soup")}


def read_checkpoint(path: Path, needs: tuple[str, ...] = (), missing: str = "") -> Any:
    """The object a checkpoint file holds (``torch.load``); InputError for a missing file or one torch cannot
    read, and ``"{path}: {missing}"`` when it is not a dict holding every key of ``needs``."""
    if not path.is_file():
        raise InputError(f"{path}: checkpoint not found")
    try:
        # weights_only=False: a catfree3d checkpoint also stores optimiser and RNG state (numpy arrays); only
        # load checkpoints you trained or trust.
        checkpoint = torch.load(path, map_location="cpu", weights_only=False)
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError) as exc:
        raise InputError(f"{path}: not a catfree3d checkpoint ({type(exc).__name__}: {exc})") from None
    if needs and not (isinstance(checkpoint, dict) and all(key in checkpoint for key in needs)):
        raise InputError(f"{path}: {missing}")
    return checkpoint


def write_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """``torch.save`` of ``state`` to ``path``, atomically (a crash never leaves half a checkpoint)."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    write_bytes_atomic(path, buffer.getvalue())


def load_checkpoint(path: str | Path) -> tuple[CatFree3D, dict[str, Any]]:
    """The model (eval mode) of a checkpoint file and its record; InputError for a missing/bad file."""
    path = Path(path)
    checkpoint = read_checkpoint(path)
    try:
        model = CatFree3D.from_checkpoint(checkpoint)
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise InputError(f"{path}: not a catfree3d checkpoint ({type(exc).__name__}: {exc})") from None
    return model, checkpoint_record(path, checkpoint)

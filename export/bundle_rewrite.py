"""Changing a finished bundle folder safely: work on a copy, swap it in only once it loads as a bundle.

``catfree3d fit-confidence`` (:func:`catfree3d.export.confidence_fit.refit_bundle`) and ``catfree3d
upgrade-bundle`` (:func:`catfree3d.export.bundle_upgrade.upgrade_bundle`) both rewrite some files of a bundle and
keep the rest; neither needs torch.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from catfree3d.atomic import replace_dir, staging_dir
from catfree3d.runtime.bundle import Bundle
from catfree3d.runtime.errors import InputError


@contextmanager
def rewritten_bundle(source: Path, out: Path) -> Iterator[Path]:
    """A copy of the bundle folder ``source`` beside ``out``, for the block to change; when the block ends without
    an error and the copy loads as a bundle (:meth:`Bundle.load`: every hash the manifest lists), it replaces
    ``out`` as a whole, else it is removed and ``out`` stays as it was. ``out`` may be ``source`` itself, or a new
    or empty folder (InputError for anything else, before any copy)."""
    if out.resolve() != source.resolve() and out.exists() and not (out.is_dir() and not any(out.iterdir())):
        raise InputError(f"{out}: exists and is not this bundle or an empty folder; refusing to replace it")
    staging = staging_dir(out)
    try:
        shutil.copytree(source, staging, dirs_exist_ok=True)
        yield staging
        Bundle.load(staging)
        replace_dir(staging, out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)

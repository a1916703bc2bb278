"""The one rule for showing a path in anything that is shipped or committed (manifests, reports): no machine paths.

A path inside the working folder is shown relative to it (POSIX separators); any other path by its file name only.
"""

from __future__ import annotations

import os
from pathlib import Path


def display_path(path: str | os.PathLike[str]) -> str:
    """``path`` relative to the working folder when inside it, else its name (``/data/x/train.json`` ->
    ``train.json``; ``data/train.json`` stays ``data/train.json``)."""
    resolved = Path(path).resolve()
    try:
        return resolved.relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return resolved.name

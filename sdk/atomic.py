"""Atomic file writes and folder swaps: a failure (or a crash) never leaves a half-written file at the destination.

Each writer puts the bytes into a temporary file in the destination's folder (same file system), flushes it to
disk, then renames it over the destination with ``os.replace`` (atomic on POSIX and Windows). The temporary file
is removed if anything fails. Missing parent folders are created. The new file gets the usual permissions
(0o666 less the umask), not the private ones of ``tempfile``.

Temporary files are named ``.<name>.<pid>-<random>.tmp``: a process killed inside the write window leaves one
behind, and :func:`remove_stale_temps` (run by the next run on its output folders) deletes those whose process is
gone. A failure to write raises InputError naming the destination (not the temporary file) and the reason, e.g.
``preds/a.json: cannot write (No space left on device)``.

A folder is built beside its destination and swapped in whole (:func:`replace_dir`): the exported bundle, the
training feature cache.
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import tempfile
from pathlib import Path

import numpy as np

from catfree3d.errors import InputError

#: Names of this module's temporary files; group 1 is the writing process's id.
_TEMP_NAME = re.compile(r"^\..+\.(\d+)-[0-9a-f]{12}\.tmp$")


def process_alive(pid: int) -> bool:
    """Whether a process with this id exists (POSIX signal 0; a process we may not signal still exists)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True
    return True


def remove_stale_temps(folder: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporary files of this module in ``folder`` whose writing process no longer runs (left by a
    killed run); returns them. Files of running processes, and every other file, are left alone."""
    removed = []
    try:
        entries = list(Path(folder).iterdir())
    except OSError:
        return removed
    for entry in entries:
        match = _TEMP_NAME.match(entry.name)
        if match and not process_alive(int(match.group(1))) and entry.is_file():
            entry.unlink(missing_ok=True)
            removed.append(entry)
    return removed


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then ``os.replace``).

    ``fsync=False`` skips flushing to disk before the rename (bulk writers: still never half-written after a process
    failure, but not durable across a power cut; ~5 ms saved per file)."""
    dest = Path(path)
    tmp = dest.with_name(f".{dest.name}.{os.getpid()}-{secrets.token_hex(6)}.tmp")
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    except OSError as exc:
        raise InputError(f"{dest}: cannot write ({exc.strerror or exc})") from None
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            if fsync:
                os.fsync(handle.fileno())
        os.replace(tmp, dest)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(f"{dest}: cannot write ({exc.strerror or exc})") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_image_atomic(path: str | os.PathLike[str], rgb: np.ndarray) -> None:
    """Encode an (H, W, 3) uint8 RGB image in the format named by the path's suffix (.png, .jpg, ...) and write it
    atomically. Raises InputError for an unsupported suffix or an image of the wrong shape/dtype."""
    import cv2  # cv2 is a runtime dependency; imported here so that importing this module stays cheap

    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError(f"{path}: expected an (H, W, 3) uint8 RGB image, got {rgb.dtype} {rgb.shape}")
    suffix = Path(path).suffix.lower()
    try:
        ok, encoded = cv2.imencode(suffix, np.ascontiguousarray(rgb[:, :, ::-1]))
    except cv2.error:
        ok = False
    if not ok:
        raise InputError(f"{path}: cannot encode an image as '{suffix}' (use .png or .jpg)")
    write_bytes_atomic(path, encoded.tobytes())


def staging_dir(out: str | os.PathLike[str]) -> Path:
    """A new empty folder beside ``out`` (parents created) to build ``out`` in before :func:`replace_dir`, with the
    usual folder permissions (0o777 less the umask), not the private ones of ``tempfile``."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    mask = os.umask(0o022)
    os.umask(mask)
    staging.chmod(0o777 & ~mask)
    return staging


def replace_dir(staging: str | os.PathLike[str], out: str | os.PathLike[str]) -> None:
    """Move the finished folder ``staging`` to ``out`` (same file system): an old ``out`` is renamed aside first
    and removed last, so ``out`` is always either the old folder or the new one, never a mix."""
    staging, out = Path(staging), Path(out)
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
        os.replace(out, old / out.name)
    os.replace(staging, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)

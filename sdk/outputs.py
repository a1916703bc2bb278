"""Output paths of a run, checked before any model runs: never an input, writable, one writer per folder.

:func:`check_outputs` compares every output path with every input path (resolved, symlinks followed, and by
device + inode, so hard links count) and with the other outputs, and checks that each output can be written:
an existing output must be a regular file, the nearest existing parent a writable folder. :class:`FolderLock`
keeps a second process from writing into the same output folder (``.catfree3d.lock`` holding the owner's pid; a
lock whose process is gone is taken over).
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import TracebackType

from catfree3d.atomic import process_alive
from catfree3d.errors import InputError

#: The lock file an output folder gets while a run writes into it.
LOCK_NAME = ".catfree3d.lock"

#: (label, path): the label names the option in messages, e.g. ("--boxes", Path("boxes.json")).
Labelled = tuple[str, Path]


def _identity(path: Path) -> tuple[Path, tuple[int, int] | None]:
    """(resolved path, (device, inode) when the file exists)."""
    resolved = path.resolve()
    try:
        info = resolved.stat()
    except OSError:
        return resolved, None
    return resolved, (info.st_dev, info.st_ino)


def check_not_inputs(outputs: Sequence[Labelled], inputs: Iterable[Labelled]) -> None:
    """InputError naming both paths when an output is an input (or another output): same resolved path or same
    file (device and inode)."""
    seen_paths: dict[Path, Labelled] = {}
    seen_files: dict[tuple[int, int], Labelled] = {}
    for label, path in inputs:
        resolved, inode = _identity(path)
        seen_paths.setdefault(resolved, (label, path))
        if inode is not None:
            seen_files.setdefault(inode, (label, path))
    for label, path in outputs:
        resolved, inode = _identity(path)
        other = seen_paths.get(resolved) or (seen_files.get(inode) if inode is not None else None)
        if other is not None:
            kind = "the output" if other in outputs else "the input"
            raise InputError(f"{label} {path}: is {kind} {other[0]} {other[1]}; refusing to overwrite it")
        seen_paths[resolved] = (label, path)
        if inode is not None:
            seen_files[inode] = (label, path)


def check_writable(label: str, path: Path) -> None:
    """InputError when the file ``path`` cannot be written: it exists and is not a regular file, a parent is a
    file, or the nearest existing parent folder is not writable."""
    try:
        info = path.stat()
    except OSError:
        info = None
    if info is not None and not stat.S_ISREG(info.st_mode):
        kind = "a folder" if stat.S_ISDIR(info.st_mode) else "not a regular file"
        raise InputError(f"{label} {path}: is {kind}; give a file name to write")
    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{label} {path}: cannot write: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{label} {path}: cannot write: the folder {parent} is not writable")


def check_outputs(outputs: Sequence[Labelled], inputs: Iterable[Labelled]) -> None:
    """Every output is writable and none is an input or another output (see the module docstring)."""
    check_not_inputs(outputs, inputs)
    for label, path in outputs:
        check_writable(label, path)


class FolderLock:
    """``with FolderLock(folder, label):`` holds ``folder/.catfree3d.lock`` (created with the folder) for the run;
    InputError when a running process holds it. A lock left by a killed process is taken over."""

    def __init__(self, folder: Path, label: str) -> None:
        self.path = folder / LOCK_NAME
        self.label = label
        self._held = False

    def __enter__(self) -> FolderLock:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{self.label} {self.path.parent}: cannot create the folder ({exc.strerror})") from None
        for _ in range(2):  # a stale lock is removed once, then taken
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                owner = self._owner()
                if owner is not None and process_alive(owner):
                    raise InputError(f"{self.label} {self.path.parent}: another catfree3d process (pid {owner}) is "
                                     f"writing to this folder; wait for it, or remove {self.path} if it is gone"
                                     ) from None
                self.path.unlink(missing_ok=True)
                continue
            except OSError as exc:
                raise InputError(f"{self.label} {self.path.parent}: cannot write ({exc.strerror})") from None
            with os.fdopen(fd, "w") as handle:
                handle.write(f"{os.getpid()}\n")
            self._held = True
            return self
        raise InputError(f"{self.label} {self.path.parent}: cannot take {self.path} (another process races for it)")

    def _owner(self) -> int | None:
        try:
            return int(self.path.read_text().strip())
        except (OSError, ValueError):
            return None

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if self._held and self._owner() == os.getpid():
            self.path.unlink(missing_ok=True)
        self._held = False

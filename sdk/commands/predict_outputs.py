"""`catfree3d predict`'s outputs: where each image's files go, the checks that no output is an input, the folder
locks, the JSON text (one document per image, or one line with --jsonl), atomic writes, and the notes on stderr."""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from catfree3d.errors import InputError

if TYPE_CHECKING:
    from catfree3d.box_formats import PromptSource
    from catfree3d.commands.predict_inputs import Plan


@dataclass(frozen=True)
class Outputs:
    """The files a run writes: per image its JSON document and its drawing, or one JSON-lines file."""

    json: dict[Path, Path]
    viz: dict[Path, Path]
    jsonl: Path | None

    def labelled(self) -> list[tuple[str, Path]]:
        """(option, path) of every output file."""
        files = [("--out", p) for p in self.json.values()] + [("--viz", p) for p in self.viz.values()]
        return files + ([("--out", self.jsonl)] if self.jsonl is not None else [])


def plan_outputs(plans: list[Plan], out: Path | None, viz: Path | None, jsonl: bool, batch: bool) -> Outputs:
    """Where each image's outputs go: the given files for one image, ``<stem>.json`` / ``<stem>.png`` in the
    folders for many."""
    json_files: dict[Path, Path] = {}
    viz_files: dict[Path, Path] = {}
    for plan in plans:
        if out is not None and not jsonl:
            json_files[plan.path] = out / f"{plan.path.stem}.json" if batch else out
        if viz is not None:
            viz_files[plan.path] = viz / f"{plan.path.stem}.png" if batch else viz
    return Outputs(json_files, viz_files, out if jsonl else None)


def check_paths(plans: list[Plan], outputs: Outputs, source: PromptSource, K_file: Path | None,
                bundle: Path | None) -> None:
    """No output is an input (images, box files, K, depth maps, masks, bundle files) or another output; all
    writable."""
    from catfree3d.outputs import check_outputs

    inputs: list[tuple[str, Path]] = [("image", p.path) for p in plans]
    inputs += [("--boxes", f) for f in dict.fromkeys(source.file_for(p.path) for p in plans)]
    inputs += [("--depth-map", p.depth_map) for p in plans if p.depth_map is not None]
    inputs += [("--masks", p.masks) for p in plans if p.masks is not None]
    check_outputs(outputs.labelled(), inputs + fixed_inputs(K_file, bundle))


def fixed_inputs(K_file: Path | None, bundle: Path | None) -> list[tuple[str, Path]]:
    """The input files every image of a run shares: the --K file and the bundle's files."""
    from catfree3d.runtime.bundle import default_bundle_path

    inputs = [("--K", K_file)] if K_file is not None else []
    bundle_dir = default_bundle_path() if bundle is None else bundle
    if bundle_dir.is_dir():
        inputs += [("--bundle", f) for f in sorted(bundle_dir.iterdir())]
    return inputs


def is_complete(plan: Plan, outputs: Outputs) -> bool:
    """Whether a batch image's outputs exist and are complete (its JSON parses and names this image; its
    drawing exists when one is asked for)."""
    from catfree3d.inputs import read_json

    json_path, viz_path = outputs.json[plan.path], outputs.viz.get(plan.path)
    if not json_path.is_file() or (viz_path is not None and not viz_path.is_file()):
        return False
    try:
        doc = read_json(json_path)
    except InputError:
        return False
    return isinstance(doc, dict) and doc.get("image") == str(plan.path) and isinstance(doc.get("boxes"), list)


@contextlib.contextmanager
def locked(*folders: Path | None) -> Iterator[None]:
    """Hold the lock of each output folder (see :class:`catfree3d.outputs.FolderLock`) for the run."""
    from catfree3d.outputs import FolderLock

    with contextlib.ExitStack() as stack:
        seen = set()
        for folder, label in zip(folders, ("--out", "--viz")):
            if folder is not None and folder.resolve() not in seen:
                seen.add(folder.resolve())
                stack.enter_context(FolderLock(folder, label))
        yield


def _pretty(value: Any, indent: str = "") -> str:
    """JSON with one key per line and every innermost list of numbers on one line (2-space indents)."""
    inner = indent + "  "
    if isinstance(value, dict) and value:
        items = [f"{inner}{json.dumps(k)}: {_pretty(v, inner)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + f"\n{indent}}}"
    if isinstance(value, list) and any(isinstance(v, (list, dict)) for v in value):
        return "[\n" + ",\n".join(inner + _pretty(v, inner) for v in value) + f"\n{indent}]"
    return json.dumps(value)


def dumps(doc: dict[str, Any], compact: bool) -> str:
    """The output text of one image: one JSON line when ``compact``, else indented JSON."""
    if compact:
        return json.dumps(doc, separators=(",", ":")) + "\n"
    return _pretty(doc) + "\n"


def emit(text: str, out: Path | None) -> None:
    """Write output text to the file ``out`` atomically, or to stdout when None."""
    from catfree3d.atomic import write_text_atomic

    if out is None:
        sys.stdout.write(text)
        sys.stdout.flush()
    else:
        write_text_atomic(out, text)


def note_assumed(assumed: bool) -> None:
    """Say on stderr (once per run) that the intrinsics were assumed."""
    if assumed:
        from catfree3d.inputs import DEFAULT_FOV_DEG

        print(
            f"note: no intrinsics given: assumed a {DEFAULT_FOV_DEG:g} deg horizontal field of view with the "
            "principal point at the image centre (K_assumed in the output)",
            file=sys.stderr,
        )


def note_out_of_range(outside: list[tuple[str | Path, int, tuple[str, ...]]]) -> None:
    """Say on stderr (once per run) which boxes lie outside what the bundle was trained on."""
    if outside:
        path, i, reasons = outside[0]
        more = f" (and {len(outside) - 1} more boxes)" if len(outside) > 1 else ""
        print(f"note: {path}: box {i}{more}: outside the model's training range ({', '.join(reasons)}): an "
              "extrapolation its confidence does not vouch for (out_of_range in the output)", file=sys.stderr)


def note_orientation(plans: list[Plan], exif_orientation: str) -> None:
    """Say on stderr which images carry an EXIF orientation that is being ignored."""
    tagged = [p for p in plans if p.header.orientation != 1]
    if exif_orientation == "ignore" and tagged:
        first = tagged[0]
        more = f" (and {len(tagged) - 1} more images)" if len(tagged) > 1 else ""
        print(f"note: {first.path}{more}: EXIF orientation {first.header.orientation} ignored: boxes and K are in "
              f"the stored {first.size[0]}x{first.size[1]} pixel frame (--exif-orientation apply turns it upright)",
              file=sys.stderr)

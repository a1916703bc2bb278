"""Merging Omni3D-format annotation files into one (``catfree3d data merge``), e.g. a training set and more data.

Every input is first loaded and checked as ``catfree3d data check`` does (without opening the images), so a
malformed file fails with its own message before anything is written. The merged file keeps every image and
annotation entry with all their fields, and changes only what must change for the files to live together:

- image ids are renumbered 0..N-1 in input order, annotation ids 0..M-1, and each annotation's ``image_id``
  follows its image;
- categories are united by name (ids renumbered in order of first appearance, each annotation's ``category_id``
  follows its name); a name with different ``group`` values in two inputs is an error;
- relative ``file_path`` and ``depth_path`` entries, which resolve against their input's folder, are rewritten
  relative to the output's folder (absolute ones stay as they are);
- ``info`` lists the inputs (path relative to the output's folder, image and annotation counts, their own ``info``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

from catfree3d.atomic import write_bytes_atomic
from catfree3d.errors import InputError

#: Image entry fields that hold a path relative to the annotation file's folder.
PATH_FIELDS = ("file_path", "depth_path")


def _rebased(value: str, source_dir: Path, out_dir: Path) -> str:
    """A relative path of a file in ``source_dir`` made relative to ``out_dir`` (POSIX separators); absolute
    paths unchanged."""
    if os.path.isabs(value):
        return value
    return Path(os.path.relpath(source_dir / value, out_dir)).as_posix()


def merge_omni3d(inputs: Sequence[Path], out: Path) -> dict:
    """Write the merge of the Omni3D files ``inputs`` (at least two) to ``out`` (a new JSON file, written
    atomically; never one of the inputs) and return its summary: ``{"out", "images", "annotations",
    "categories", "inputs"}``. InputError for a malformed input or conflicting category groups."""
    from catfree3d.data import load_omni3d

    if len(inputs) < 2:
        raise InputError(f"data merge: give at least two annotation files, got {len(inputs)}")
    out_resolved = out.resolve()
    for path in inputs:
        if path.resolve() == out_resolved:
            raise InputError(f"data merge: --out {out} is one of the inputs; it would be overwritten")
    if out.suffix.lower() != ".json":
        raise InputError(f"data merge: --out {out}: expected a .json file")
    for path in inputs:
        load_omni3d(path)  # the same checks as `data check`, without the images
    out_dir = out_resolved.parent
    images, annotations, categories = [], [], {}
    sources = []
    for path in inputs:
        doc = json.loads(path.read_text(encoding="utf-8"))
        source_dir = path.resolve().parent
        names = {c["id"]: c["name"] for c in doc.get("categories", [])}
        for c in doc.get("categories", []):
            name = c["name"]
            if name in categories and categories[name].get("group") != c.get("group"):
                raise InputError(f"data merge: {path}: category {name!r} has group {c.get('group')!r}, another "
                                 f"input gives it {categories[name].get('group')!r}")
            categories.setdefault(name, {**c, "id": len(categories)})
        new_ids = {}
        for image in doc["images"]:
            new_ids[image["id"]] = len(images)
            entry = {**image, "id": len(images)}
            for key in PATH_FIELDS:
                if isinstance(entry.get(key), str):
                    entry[key] = _rebased(entry[key], source_dir, out_dir)
            images.append(entry)
        for ann in doc.get("annotations", []):
            name = ann.get("category_name") or names.get(ann.get("category_id"))
            if name is None:
                raise InputError(f"data merge: {path}: annotation {ann.get('id')!r} names no category")
            category = categories.setdefault(name, {"id": len(categories), "name": name})
            annotations.append({**ann, "id": len(annotations), "image_id": new_ids[ann["image_id"]],
                                "category_id": category["id"]})
        sources.append({"file": Path(os.path.relpath(path.resolve(), out_dir)).as_posix(),
                        "images": len(doc["images"]), "annotations": len(doc.get("annotations", [])),
                        "info": doc.get("info")})
    merged = {"info": {"name": "catfree3d merged annotations", "inputs": sources}, "images": images,
              "categories": list(categories.values()), "annotations": annotations}
    out.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(out, json.dumps(merged, separators=(",", ":")).encode())
    return {"out": str(out), "images": len(images), "annotations": len(annotations),
            "categories": len(categories), "inputs": len(inputs)}

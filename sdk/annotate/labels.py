"""The labels file of an annotation session: Omni3D JSON written atomically, and read back to resume.

The file (``--out``) is an Omni3D document that ``catfree3d data check`` accepts: ``info``, ``images`` (id,
file_path relative to the file's folder, width, height, K), ``categories`` (one per label; objects without a
label are ``object``) and ``annotations``, one per object of every image opened so far, each with

- the Omni3D fields of the **label**: ``bbox2D_tight`` (the 2D prompt box), ``bbox2D_proj``, ``center_cam``,
  ``dimensions`` [w, h, l], ``R_cam``, ``bbox3D_cam``, ``depth`` (= center_cam[2]), ``valid3D`` (false once
  rejected), ``category_name``;
- the model's fields: ``confidence`` and ``model``: the model's own box for the first prompt (depth, center_cam,
  dimensions, R_cam, bbox3D_cam, confidence), so prediction and label can be compared;
- ``status`` (pending / accepted / rejected), ``label`` (the raw label), ``annotator`` (the slider depth, the
  alternative, turns, yaw_deg, scale, depth_source: what resuming needs) and ``annotator_edits``: every manual
  change that led to the label, in order (``{"op", "value", "time"}``; undone edits are removed).

The export (:func:`export`) is the same document with only the accepted objects: a training set.
Images and annotations in an existing file that the session does not show are kept as they were.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from catfree3d import __version__
from catfree3d.annotate.edits import Adjustment
from catfree3d.annotate.ops import STATUSES
from catfree3d.annotate.session import Obj, Session
from catfree3d.atomic import write_text_atomic
from catfree3d.errors import InputError
from catfree3d.runtime.geometry import box_to_2d

#: Category name of objects without a label.
UNLABELLED = "object"


def _category(label: Any) -> str:
    return label.strip() if isinstance(label, str) and label.strip() else UNLABELLED


def document(session: Session, path: Path, accepted_only: bool = False, kept: dict | None = None) -> dict:
    """The Omni3D document of the session for a file at ``path`` (file paths relative to its folder)."""
    images, annotations = [], []
    for index, entry in enumerate(session.images):
        if not entry.visited:
            continue
        images.append({"id": index + 1, "file_path": os.path.relpath(entry.path.resolve(), path.parent.resolve()),
                       "width": entry.size[0], "height": entry.size[1], "K": entry.K.tolist(),
                       "K_source": entry.K_source})
        for o in entry.objects:
            if accepted_only and o.status != "accepted":
                continue
            annotations.append(_annotation(session, index, o))
    if kept:
        images += kept["images"]
        annotations += kept["annotations"]
    names = sorted({a["category_name"] for a in annotations})
    ids = {name: i + 1 for i, name in enumerate(names)}
    for a in annotations:
        a["category_id"] = ids[a["category_name"]]
    return {
        "info": {"generator": f"catfree3d {__version__} annotate", "checkpoint_sha256":
                 session.predictor.checkpoint_sha256, "revision": session.revision,
                 "saved": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                 "convention": "camera x right, y down, z forward (m); dimensions [w, h, l] with l on local x, h on "
                 "local y, w on local z; R_cam object->camera; bbox3D_cam in Omni3D vertex order"},
        "images": images,
        "categories": [{"id": ids[n], "name": n} for n in names],
        "annotations": annotations,
    }


def _annotation(session: Session, index: int, o: Obj) -> dict:
    entry = session.images[index]
    box = session.box(index, o)
    corners = np.asarray(box["bbox3D_cam"])
    proj = box_to_2d(corners, entry.K, np.asarray(entry.size, dtype=np.float64))[0]
    from catfree3d.box3d import json_ready

    return {
        "id": o.id, "image_id": index + 1, "category_name": _category(o.label), "label": o.label,
        "bbox2D_tight": o.bbox2D, "bbox2D_proj": json_ready(proj),
        "center_cam": box["center_cam"], "dimensions": box["dimensions"], "R_cam": box["R_cam"],
        "bbox3D_cam": box["bbox3D_cam"], "depth": box["center_cam"][2],
        "valid3D": o.status != "rejected", "status": o.status, "confidence": box["confidence"],
        "model": o.model or session.model_box(index, o),
        "annotator": {"depth": round(o.depth, 6), "depth_source": o.depth_source, "alternative": o.alt,
                      "alternative_source": box["alternative_source"], **o.adj.to_dict()},
        "annotator_edits": o.edits,
    }


class LabelsWriter:
    """Rewrites the labels file atomically after each change (``Session(on_change=LabelsWriter(...))``).

    ``kept`` holds the images and annotations of the existing file that this session does not show."""

    def __init__(self, path: Path, kept: dict | None = None) -> None:
        self.path = path
        self.kept = kept

    def __call__(self, session: Session) -> None:
        write_text_atomic(self.path, json.dumps(document(session, self.path, kept=self.kept), indent=1) + "\n")


def export(session: Session, path: Path) -> dict:
    """Write the accepted objects of every opened image to ``path`` (Omni3D, atomically); returns counts."""
    with session.lock:
        doc = document(session, path, accepted_only=True)
    write_text_atomic(path, json.dumps(doc, indent=1) + "\n")
    return {"file": str(path), "images": len(doc["images"]), "annotations": len(doc["annotations"])}


# ------------------------------------------------------------------------------------------------- resuming


def read_labels(path: Path, images: list[Path]) -> tuple[dict[int, tuple[np.ndarray, list[Obj]]], dict]:
    """The objects saved in an existing labels file, per index into ``images`` (matched by resolved path), with
    the image's saved K; and the images / annotations of the file that match none of ``images`` (kept as is).

    Raises InputError naming the file and the annotation for anything it cannot read."""
    from catfree3d.inputs import read_json

    data = read_json(path)
    source = str(path)
    if not isinstance(data, dict) or not isinstance(data.get("images"), list) \
            or not isinstance(data.get("annotations"), list):
        raise InputError(f'{source}: not a labels file (an Omni3D object with "images" and "annotations")')
    by_path = {p.resolve(): i for i, p in enumerate(images)}
    index_of: dict[object, int] = {}
    kept: dict[str, list] = {"images": [], "annotations": []}
    out: dict[int, tuple[np.ndarray, list[Obj]]] = {}
    for j, img in enumerate(data["images"]):
        if not isinstance(img, dict) or not isinstance(img.get("file_path"), str):
            raise InputError(f'{source}: image {j}: expected an object with a "file_path"')
        resolved = (path.parent / img["file_path"]).resolve()
        if resolved in by_path:
            index_of[img.get("id")] = by_path[resolved]
            out[by_path[resolved]] = (np.asarray(img.get("K"), dtype=np.float64), [])
        else:
            kept["images"].append(img)
    kept_ids = {img.get("id") for img in kept["images"]}
    for j, ann in enumerate(data["annotations"]):
        if not isinstance(ann, dict):
            raise InputError(f"{source}: annotation {j}: expected an object")
        if ann.get("image_id") in kept_ids:
            kept["annotations"].append(ann)
        elif ann.get("image_id") in index_of:
            out[index_of[ann["image_id"]]][1].append(_read_obj(ann, f"{source}: annotation {ann.get('id', j)}"))
        else:
            raise InputError(f"{source}: annotation {ann.get('id', j)}: image_id {ann.get('image_id')!r} "
                             "names no image")
    if any(len({o.id for o in objs}) != len(objs) for _, objs in out.values()):
        raise InputError(f"{source}: duplicate annotation ids")
    return out, kept


def _read_obj(ann: dict, where: str) -> Obj:
    try:
        a = ann["annotator"]
        status = ann.get("status", "pending")
        if status not in STATUSES:
            raise ValueError(f"status {status!r} is not one of {', '.join(STATUSES)}")
        bbox = [float(v) for v in ann["bbox2D_tight"]]
        if len(bbox) != 4:
            raise ValueError("bbox2D_tight must have 4 numbers")
        depth = float(a["depth"])
        if not depth > 0:
            raise ValueError(f"annotator depth must be > 0, got {depth}")
        edits = ann.get("annotator_edits", [])
        if not isinstance(edits, list):
            raise ValueError("annotator_edits must be a list")
        return Obj(id=int(ann["id"]), bbox2D=bbox, label=ann.get("label"), depth=depth,
                   depth_source=str(a.get("depth_source", "labels file")), alt=int(a.get("alternative", 0)),
                   adj=Adjustment.from_dict(a), status=status, edits=edits, model=ann.get("model"))
    except KeyError as exc:
        raise InputError(f"{where}: missing field {exc}") from None
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: {exc}") from None

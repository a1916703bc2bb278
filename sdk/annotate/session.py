"""The state of one annotation session: images, their objects, predictions, undo / redo, revisions and the file.

An :class:`Obj` is one object's prompt (2D box, label, depth) plus the annotator's choices (which alternative box,
the :class:`~catfree3d.annotate.edits.Adjustment`, the status) and the log of its edits. Its 3D box is the
model's prediction for the prompt (:meth:`Session.alternatives`) adjusted by the annotator; it is recomputed from
those inputs, never edited directly, so a depth change re-predicts and keeps the turns and nudges.

Every change goes through :meth:`Session.edit` (or ``add`` / ``undo`` / ``redo``): under one lock it checks the
caller's ``revision`` (a stale tab gets :class:`Conflict` instead of overwriting newer work), applies the change,
bumps the revision and rewrites the labels file atomically (:mod:`catfree3d.annotate.labels`).
"""

from __future__ import annotations

import copy
import json
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from catfree3d.annotate.edits import Adjustment, apply
from catfree3d.annotate.ops import EDIT_OPS, log_entry
from catfree3d.annotate.predictor import Candidate
from catfree3d.errors import InputError
from catfree3d.inputs import check_boxes, load_image

if TYPE_CHECKING:
    from catfree3d.annotate.predictor import Predictor

#: Depth (m) of a drawn box when there is no depth map, no --depth and no other object on the image.
DEFAULT_DEPTH_M = 3.0
#: Neighbouring depths (factors on the slider's depth) whose best boxes are offered as alternatives.
NEIGHBOUR_DEPTH_FACTORS = (0.85, 1.15)
#: Two boxes count as the same alternative when their corners lie within this fraction of the box diagonal.
SAME_BOX_FRACTION = 0.1
#: At most this many alternatives are offered per object.
MAX_ALTERNATIVES = 5
#: Predictions kept in memory (least recently used dropped first).
CACHE_SIZE = 512
#: Undo steps kept.
UNDO_LIMIT = 200


class Conflict(Exception):
    """The caller's revision is not the current one: another tab changed the labels since it last loaded."""


class NotFound(Exception):
    """No such image or object."""


@dataclass
class Obj:
    """One object: prompt, the annotator's choices and edit log (what is saved; the box is derived)."""

    id: int
    bbox2D: list[float]  #: [x1, y1, x2, y2] pixels
    label: Any  #: any JSON value, passed through
    depth: float  #: the slider's depth, metres (the prompt depth given to the model)
    depth_source: str  #: "boxes file", "depth map", "--depth", "other objects", "default" or "labels file"
    alt: int = 0  #: index into the alternatives (0 = the model's most confident box)
    adj: Adjustment = field(default_factory=Adjustment)
    status: str = "pending"
    edits: list[dict] = field(default_factory=list)  #: annotator_edits: {"op", "value", "time"} in order
    model: dict | None = None  #: the model's own box for the first prompt (filled on first prediction)

    @property
    def surface(self) -> bool:
        """Whether the depth is of the visible surface (read from the depth map; the slider then moves that surface
        depth and the model places the centre behind it), not of the box centre."""
        return self.depth_source == "depth map"


@dataclass(frozen=True)
class Alternative:
    """One candidate box and where it came from: "model", "proposal k" (k-th most confident) or "depth x0.85"."""

    box: Candidate
    source: str


@dataclass
class ImageEntry:
    """One image of the session: its path, name relative to the image root, size (W, H), K and objects."""

    path: Path
    name: str
    size: tuple[int, int]
    K: np.ndarray
    K_source: str
    default_depth: float | None  #: --depth, if given
    depth_map: Path | None  #: the image's depth map file, if given (read when a box is drawn)
    objects: list[Obj]
    visited: bool = False  #: shown in the page or loaded from the labels file: saved in --out


class Session:
    """All images and objects of one ``catfree3d annotate`` run, with the model and the labels file.

    ``on_change(session)`` is called under the lock after every change (the labels-file writer).
    """

    def __init__(self, images: list[ImageEntry], predictor: Predictor, on_change: Any = None) -> None:
        self.images = images
        self.predictor = predictor
        self.revision = 0
        self.lock = threading.RLock()
        self._on_change = on_change
        self._next_id = 1 + max((o.id for im in images for o in im.objects), default=0)
        self._undo: list[tuple[int, list[Obj], list[Obj]]] = []
        self._redo: list[tuple[int, list[Obj], list[Obj]]] = []
        self._cache: OrderedDict[tuple, list[Alternative]] = OrderedDict()
        self._boxes: dict[int, tuple[tuple, dict[str, Any]]] = {}
        self._rgb: OrderedDict[int, np.ndarray] = OrderedDict()
        self._maps: OrderedDict[int, np.ndarray | None] = OrderedDict()

    def reserve_ids(self, largest: int) -> None:
        """Never give a new object an id <= ``largest`` (ids used elsewhere in the labels file)."""
        self._next_id = max(self._next_id, largest + 1)

    # ------------------------------------------------------------------------------------------ lookups

    def image(self, index: int) -> ImageEntry:
        if not 0 <= index < len(self.images):
            raise NotFound(f"image {index}: no such image (the session has {len(self.images)})")
        return self.images[index]

    def obj(self, index: int, obj_id: int) -> Obj:
        for o in self.image(index).objects:
            if o.id == obj_id:
                return o
        raise NotFound(f"image {index}: object {obj_id}: no such object")

    def _kept(self, store: OrderedDict[int, Any], index: int, read: Any) -> Any:
        """``store[index]``, else ``read()`` kept there (the 4 most recently used images' values)."""
        with self.lock:
            if index in store:
                store.move_to_end(index)
                return store[index]
        value = read()
        with self.lock:
            store[index] = value
            while len(store) > 4:
                store.popitem(last=False)
        return value

    def rgb(self, index: int) -> np.ndarray:
        """The image's (H, W, 3) uint8 RGB pixels (a few kept in memory)."""
        return self._kept(self._rgb, index, lambda: load_image(self.image(index).path))

    def depth_map(self, index: int) -> np.ndarray | None:
        """The image's depth map (H, W) m (NaN = no depth), None without one (a few kept in memory)."""
        from catfree3d.inputs import load_depth_map

        entry = self.image(index)
        return self._kept(self._maps, index, lambda: load_depth_map(entry.depth_map, entry.size)
                          if entry.depth_map is not None else None)

    def _spread(self, index: int, bbox: list[float]) -> np.ndarray:
        """The depth-map spread (4,) of a box (the prompt's ``dq`` fields), NaN without a map or a valid depth in
        its central region."""
        from catfree3d.depth_prompts import surface_depths

        return surface_depths(self.depth_map(index), np.array([bbox]), self.predictor.depth_map_rule)[1][0]

    # -------------------------------------------------------------------------------------- predictions

    def alternatives(self, index: int, bbox: list[float], depth: float, surface: bool = False
                     ) -> list[Alternative]:
        """The candidate boxes for a 2D box at a depth (of the box centre, or of the visible surface where
        ``surface``: the model also sees the depth map's spread in the box): the model's choice, its distinct
        proposals, then the best boxes at the neighbouring depths (NEIGHBOUR_DEPTH_FACTORS) when distinct; at most
        MAX_ALTERNATIVES.

        One model call (the three depths are three objects of one batch); results are cached by input."""
        key = (index, tuple(round(v, 6) for v in bbox), round(depth, 6), surface)
        with self.lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
        entry = self.image(index)
        depths = [depth] + [depth * f for f in NEIGHBOUR_DEPTH_FACTORS]
        n = len(depths)
        spread = np.tile(self._spread(index, bbox), (n, 1)) if surface else None  # a ratio: the same at any depth
        results = self.predictor.predict(index, self.rgb(index), np.array([bbox] * n), np.array(depths), entry.K,
                                         np.full(n, surface), spread)
        best, proposals = results[0]
        found = [Alternative(best, "model")]
        candidates = [Alternative(c, f"proposal {j + 1}") for j, c in enumerate(proposals)]
        candidates += [Alternative(b, f"depth x{f:g}") for (b, _), f in zip(results[1:], NEIGHBOUR_DEPTH_FACTORS)]
        for cand in candidates:
            if len(found) >= MAX_ALTERNATIVES:
                break
            if not any(_same_box(cand.box.corners, kept.box.corners) for kept in found):
                found.append(cand)
        with self.lock:
            self._cache[key] = found
            while len(self._cache) > CACHE_SIZE:
                self._cache.popitem(last=False)
        return found

    def box(self, index: int, o: Obj, depth: float | None = None) -> dict[str, Any]:
        """The object's labelled box (at ``depth`` instead of its own when given), JSON-ready, with the number
        of alternatives: center_cam, dimensions, R_cam, bbox3D_cam (metres, camera frame), confidence."""
        from catfree3d.box3d import json_ready

        key = (index, tuple(o.bbox2D), o.depth, o.surface, o.alt, json.dumps(o.adj.to_dict()))
        if depth is None:
            with self.lock:
                kept = self._boxes.get(o.id)
            if kept is not None and kept[0] == key:
                return kept[1]
        alts = self.alternatives(index, o.bbox2D, o.depth if depth is None else depth, o.surface)
        alt = alts[min(o.alt, len(alts) - 1)]
        center, dims, R, corners = apply(alt.box.center, alt.box.dims, alt.box.R, o.adj)
        out = {
            "center_cam": json_ready(center),
            "dimensions": json_ready(dims),
            "R_cam": json_ready(R),
            "bbox3D_cam": json_ready(corners),
            "confidence": json_ready(alt.box.confidence),
            "alternative": min(o.alt, len(alts) - 1),
            "alternatives": len(alts),
            "alternative_source": alt.source,
        }
        if depth is None:  # the saved label: kept per object, so saving a long session re-predicts nothing
            with self.lock:
                self._boxes[o.id] = (key, out)
        return out

    def model_box(self, index: int, o: Obj) -> dict[str, Any]:
        """The model's own box (alternative 0, no adjustment) for the object's current prompt, JSON-ready."""
        from catfree3d.box3d import json_ready

        box = self.alternatives(index, o.bbox2D, o.depth, o.surface)[0].box
        return {"depth": json_ready(o.depth), "center_cam": json_ready(box.center), "dimensions": json_ready(box.dims),
                "R_cam": json_ready(box.R), "bbox3D_cam": json_ready(box.corners),
                "confidence": json_ready(box.confidence)}

    def visit(self, index: int) -> None:
        """Predict every object of an image (fills each object's ``model`` box) and mark the image saved."""
        entry = self.image(index)
        with self.lock:
            for o in entry.objects:
                if o.model is None:
                    o.model = self.model_box(index, o)
            if not entry.visited:
                entry.visited = True
                self._changed()

    # ------------------------------------------------------------------------------------------ changes

    def check_revision(self, revision: object) -> None:
        if isinstance(revision, bool) or not isinstance(revision, int):
            raise InputError(f"revision: expected an integer, got {revision!r}")
        if revision != self.revision:
            raise Conflict(f"revision {revision} is stale: the labels are at revision {self.revision} (changed in "
                           "another tab?); reload the page")

    def add(self, index: int, revision: object, bbox: object, label: Any = None) -> Obj:
        """A new object for a drawn 2D box, predicted at the image's default depth (see :meth:`initial_depth`)."""
        with self.lock:
            self.check_revision(revision)
            entry = self.image(index)
            box = check_boxes([bbox], entry.size, "bbox2D")[0].tolist()
            depth, source = self.initial_depth(index, box)
            before = copy.deepcopy(entry.objects)
            o = Obj(id=self._next_id, bbox2D=box, label=label, depth=depth, depth_source=source)
            o.model = self.model_box(index, o)
            o.edits.append(log_entry("add", {"bbox2D": box, "depth": round(depth, 6)}))
            self._next_id += 1
            entry.objects.append(o)
            entry.visited = True
            self._commit(index, before)
            return o

    def initial_depth(self, index: int, bbox: list[float]) -> tuple[float, str]:
        """Depth (m) and its source for a new box: the depth map (by the bundle's depth-map rule), else --depth,
        else the median of the image's other objects, else DEFAULT_DEPTH_M."""
        from catfree3d.inputs import depths_from_map

        entry = self.image(index)
        if entry.depth_map is not None:
            try:
                dmap = self.depth_map(index)
                assert dmap is not None  # the entry has a depth map
                depth = depths_from_map(dmap, np.array([bbox]), rule=self.predictor.depth_map_rule)
                return float(depth[0]), "depth map"
            except InputError:
                pass  # no valid depth under this box: fall through to the next source
        if entry.default_depth is not None:
            return entry.default_depth, "--depth"
        if entry.objects:
            return float(np.median([o.depth for o in entry.objects])), "other objects"
        return DEFAULT_DEPTH_M, "default"

    def edit(self, index: int, obj_id: int, revision: object, op: str, value: Any) -> Obj | None:
        """Apply one edit (see EDIT_OPS) to an object; returns it (None once deleted). InputError for a bad value."""
        if op not in EDIT_OPS:
            raise InputError(f"op: unknown edit '{op}' (one of {', '.join(EDIT_OPS)})")
        with self.lock:
            self.check_revision(revision)
            entry = self.image(index)
            o = self.obj(index, obj_id)
            before = copy.deepcopy(entry.objects)
            logged = EDIT_OPS[op](self, entry, o, value)
            if op == "delete":
                entry.objects = [x for x in entry.objects if x.id != obj_id]
            else:
                o.edits.append(log_entry(op, logged))
            self._commit(index, before)
            return None if op == "delete" else o

    def undo(self, revision: object) -> int:
        """Undo the last change; returns the index of the image it touched. InputError when there is none."""
        return self._step(revision, self._undo, self._redo, "undo")

    def redo(self, revision: object) -> int:
        """Redo the last undone change; returns the index of the image it touched."""
        return self._step(revision, self._redo, self._undo, "redo")

    def _step(self, revision: object, source: list, target: list, name: str) -> int:
        with self.lock:
            self.check_revision(revision)
            if not source:
                raise InputError(f"{name}: nothing to {name}")
            index, before, after = source.pop()
            self.images[index].objects = copy.deepcopy(before)
            target.append((index, after, before))
            self._changed()
            return index

    def _commit(self, index: int, before: list[Obj]) -> None:
        self._undo.append((index, before, copy.deepcopy(self.images[index].objects)))
        del self._undo[:-UNDO_LIMIT]
        self._redo.clear()
        self._changed()

    def _changed(self) -> None:
        self.revision += 1
        if self._on_change is not None:
            self._on_change(self)


def _same_box(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two boxes' corners (8, 3) lie within SAME_BOX_FRACTION of a's diagonal of each other."""
    diag = float(np.linalg.norm(a.max(axis=0) - a.min(axis=0)))
    return float(np.linalg.norm(a - b, axis=1).max()) <= SAME_BOX_FRACTION * max(diag, 1e-9)

"""Summary statistics of a synthetic set, for docs/DATA.md: ``python -m catfree3d.synth.stats FILE.json``.

Prints one JSON object: per family (the images' ``scene`` field: ``indoor``, ``indoor_dense``, ``outdoor``) the
images, objects per image and the distributions below; images per shape (width x height), objects per image, per-category counts (with the group and the [min, max] of w, h and l), and 5 / 25 / 50 / 75 / 95th percentiles of the object depth (camera z
of the box centre, m), the largest and smallest dimension (m), the height of the visible 2D box (``bbox2D_tight``,
pixels), the visibility and ``proj_to_tight_width``: the width of the projected 3D box (``bbox2D_proj``) over that
of ``bbox2D_tight`` for the untruncated objects (how much looser the only 2D box of data labelled in 3D alone is),
over all written objects and per category. The file is read and validated with
:func:`catfree3d.data.load_omni3d`.
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from catfree3d.data import IgnoreRules, load_omni3d
from catfree3d.errors import InputError

_Q = (5, 25, 50, 75, 95)


def _pct(values: list[float]) -> list[float] | None:
    return [round(float(v), 2) for v in np.percentile(values, _Q)] if values else None


def _ranges(group: list) -> list[list[float]]:
    """[[min, max] of w, of h, of l] (m) over the objects."""
    d = np.array([o.dimensions for o in group])
    return [[round(float(d[:, k].min()), 2), round(float(d[:, k].max()), 2)] for k in range(3)]


def summarise(path: str | Path) -> dict:
    """The statistics of one annotation file (see the module docstring)."""
    ds = load_omni3d(path, rules=IgnoreRules.none())
    raw = json.loads(Path(path).read_text(encoding="utf-8"))
    objs = ds.objects()
    family = {r["id"]: r.get("scene", "indoor") for r in raw["images"]}
    fam_objs: dict[str, list] = {}
    per_image: dict[str, list] = {}
    for rec in ds.images:
        fam_objs.setdefault(family[rec.id], []).extend(rec.objects)
        per_image.setdefault(family[rec.id], []).append(len(rec.objects))
    by_cat: dict[str, list] = {}
    for o in objs:
        by_cat.setdefault(o.category, []).append(o)

    def dist(group: list) -> dict:
        return {
            "depth_m": _pct([o.depth for o in group]),
            "max_dim_m": _pct([float(o.dimensions.max()) for o in group]),
            "min_dim_m": _pct([float(o.dimensions.min()) for o in group]),
            "height_px": _pct([float(o.bbox2D_tight[3] - o.bbox2D_tight[1]) for o in group]),
            "visibility": _pct([o.visibility for o in group]),
            "proj_to_tight_width": _pct([float((o.bbox2D_proj[2] - o.bbox2D_proj[0])
                                               / (o.bbox2D_tight[2] - o.bbox2D_tight[0]))
                                         for o in group if o.truncation == 0]),
        }

    return {
        "file": str(path), "images": len(ds.images), "objects": len(objs),
        "objects_per_image": round(len(objs) / max(len(ds.images), 1), 2),
        "families": {name: {"images": n, "objects_per_image": round(len(fam_objs[name]) / n, 2),
                            "objects_per_image_pct": _pct(per_image[name]), **dist(fam_objs[name])}
                     for name, n in Counter(family.values()).items()},
        "shapes": dict(Counter(f"{r.width}x{r.height}" for r in ds.images).most_common()),
        "groups": dict(Counter(o.group for o in objs)),
        "all": dist(objs),
        "categories": {name: {"group": g[0].group, "count": len(g), "whl_range_m": _ranges(g), **dist(g)}
                       for name, g in sorted(by_cat.items(), key=lambda kv: -len(kv[1]))},
    }


def main(argv: list[str] | None = None) -> None:
    """Print the statistics of each file named on the command line (bad input: one line ``error: ...``, exit 2)."""
    try:
        for path in argv if argv is not None else sys.argv[1:]:
            print(json.dumps(summarise(path)))
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()

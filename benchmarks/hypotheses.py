"""Do the proposals carry information? Spread, oracle, selection rules and ambiguity of a bundle on a test split.

For every evaluated object (GT 2D box, GT centre depth, the split's K) the bundle samples ``--samples`` proposals
with ``--steps`` DDIM steps (``--eta`` for stochastic DDIM) and this script scores, by IoU3D against the GT box:
- ``chosen``: the spec's min-mu proposal (what a user gets);
- ``random``: a proposal drawn uniformly (a fixed generator);
- ``mean``: the proposals' mean box parameters, decoded (rotation re-orthonormalised by the decoder);
- ``mode``: a vote: the proposal with the most others within 10% of its box diagonal (corner distance), ties to
  the smaller mu;
- ``oracle``: the best proposal by IoU3D (best-of-P, needs the GT: an upper bound for any selection).
It reports these per category group and per category with the proposals' spread (the runtime's ``spread_m`` and
``spread_deg``), the Spearman rank correlation of the spread, of the confidence and of mu alone (the network's
own uncertainty, what exp(-mu) ranks by) with the error 1 - IoU3D,
and where the chosen boxes fail (IoU3D < 0.25): wrong extent along the viewing ray, a 90 deg yaw turn of a
near-square footprint, or a thin object.

    python benchmarks/hypotheses.py --data data/synth/test.json --bundle sdk/models/default --out docs/hypotheses/indoor
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from catfree3d.data import IgnoreRules, load_omni3d
from catfree3d.evaluation.model_method import load_pipeline
from catfree3d.evaluation.context import ImageContext, sampler_seed
from catfree3d.metrics import iou_3d
from catfree3d.runtime import box_params
from catfree3d.runtime.geometry import box_corners
from catfree3d.runtime.sampler import min_mu_index
from catfree3d.runtime.spread import corner_distance, rotation_distance

RULES = ("chosen", "random", "mean", "mode", "oracle")
MODE_RADIUS = 0.10  # of the box diagonal


def _mode_index(corners: np.ndarray, mu: np.ndarray) -> int:
    """The voted proposal of one object: corners (P, 8, 3), mu (P,)."""
    d = corner_distance(corners[:, None], corners[None])
    diag = np.linalg.norm(corners[:, 6] - corners[:, 0], axis=-1)
    votes = (d < MODE_RADIUS * diag[:, None]).sum(axis=1)
    best = np.flatnonzero(votes == votes.max())
    return int(best[np.argmin(mu[best])])


def _failure_kinds(ctx: ImageContext, k: int, corners: np.ndarray, R: np.ndarray, dims: np.ndarray) -> list[str]:
    """Why object k's chosen box (corners (8, 3), R (3, 3), dims (3,)) is wrong, among the ambiguous cases."""
    obj = ctx.objects[k]
    gt_dims, gt_R = np.asarray(obj.dimensions), np.asarray(obj.R_cam)
    ray = np.asarray(obj.center_cam) / np.linalg.norm(obj.center_cam)
    extent = lambda rot, d: float(np.sum(np.abs(ray @ rot) * np.array([d[2], d[1], d[0]])))  # l on x, h on y, w on z
    kinds = []
    ratio = extent(R, dims) / extent(gt_R, gt_dims)
    if not 1 / 1.5 <= ratio <= 1.5:
        kinds.append("ray extent off by > 1.5x")
    w, l = gt_dims[0], gt_dims[2]
    if abs(l - w) / max(l, w) < 0.25 and 60 <= float(rotation_distance(R, gt_R)) <= 120:
        kinds.append("90 deg turn, near-square footprint")
    if gt_dims.min() < 0.1:
        kinds.append("thin (< 10 cm)")
    return kinds or ["other"]


def evaluate(data: Path, bundle: Path | None, samples: int, steps: int | None, eta: float | None,
             limit: int | None) -> dict:
    """Per-object records of the bundle on ``data`` (see the module docstring)."""
    pipeline, name = load_pipeline(bundle, None)
    bp = pipeline.spec.box_params
    pick = np.random.default_rng(0)
    rows: list[dict] = []
    for record in load_omni3d(data, rules=IgnoreRules.test()).images[:limit]:
        ctx = ImageContext.from_record(record)
        if not ctx.objects:
            continue
        out = pipeline.predict(ctx.image_rgb, ctx.boxes, ctx.depths, record.K, samples=samples, steps=steps,
                               eta=eta, seed=sampler_seed(0, record.id), return_proposals=True)
        props = out.proposals
        n, p = props["mu"].shape
        frame = (ctx.boxes, ctx.depths, np.zeros(n, dtype=bool), record.K, np.array([record.width, record.height]))
        mc, md, mR = box_params.decode(bp, props["params"].mean(axis=1), *frame)
        mean_corners = box_corners(mc, md, mR)
        iou_all = iou_3d(props["corners"].reshape(-1, 8, 3), np.repeat(ctx.gt_corners, p, axis=0)).reshape(n, p)
        iou_chosen = iou_all[np.arange(n), min_mu_index(props["mu"])]  # the chosen box is one of the proposals
        iou_mean = iou_3d(mean_corners, ctx.gt_corners)
        for k, obj in enumerate(ctx.objects):
            mode = _mode_index(props["corners"][k], props["mu"][k])
            rows.append({
                "category": obj.category, "group": obj.group or "-",
                "chosen": float(iou_chosen[k]), "random": float(iou_all[k, pick.integers(p)]),
                "mean": float(iou_mean[k]), "mode": float(iou_all[k, mode]), "oracle": float(iou_all[k].max()),
                "spread_m": float(out.spread_m[k]), "spread_deg": float(out.spread_deg[k]),
                "diag_m": float(np.linalg.norm(ctx.gt_corners[k, 6] - ctx.gt_corners[k, 0])),
                "confidence": float(out.confidence[k]), "mu": float(out.mu[k]),
                "failure": (_failure_kinds(ctx, k, out.corners[k], out.R[k], out.dims[k])
                            if iou_chosen[k] < 0.25 else []),
            })
    return {"bundle": name, "data": str(data), "samples": samples, "steps": steps, "eta": eta, "objects": rows}


def summarise(result: dict) -> dict:
    """Tables of :func:`evaluate`'s records: by group and category, rank correlations, failure kinds."""
    rows = result["objects"]

    def block(sel: list[dict]) -> dict:
        out = {"objects": len(sel)}
        out.update({r: 100 * float(np.mean([x[r] for x in sel])) for r in RULES})
        out["spread_cm"] = 100 * float(np.median([x["spread_m"] for x in sel]))
        out["spread_deg"] = float(np.median([x["spread_deg"] for x in sel]))
        return out

    groups = sorted({r["group"] for r in rows})
    cats = sorted({r["category"] for r in rows})
    err = np.array([1 - r["chosen"] for r in rows])

    def rho(key: str, scale: str | None = None) -> float:
        v = np.array([r[key] / (r[scale] if scale else 1.0) for r in rows])
        return float(spearmanr(v, err).statistic)

    failures: dict[str, dict] = {}
    failed = [r for r in rows if r["failure"]]
    for r in failed:
        for kind in r["failure"]:
            f = failures.setdefault(kind, {"objects": 0, "chosen": 0.0, "oracle": 0.0})
            f["objects"] += 1
            f["chosen"] += r["chosen"]
            f["oracle"] += r["oracle"]
    for f in failures.values():
        f["chosen"] = 100 * f["chosen"] / f["objects"]
        f["oracle"] = 100 * f["oracle"] / f["objects"]
    return {
        "all": block(rows), "groups": {g: block([r for r in rows if r["group"] == g]) for g in groups},
        "categories": {c: block([r for r in rows if r["category"] == c]) for c in cats},
        "spearman_error": {"spread_m": rho("spread_m"), "spread_m / diagonal": rho("spread_m", "diag_m"),
                           "spread_deg": rho("spread_deg"), "-confidence": -rho("confidence"), "mu": rho("mu")},
        "failures": {"chosen below 0.25": len(failed), "of objects": len(rows), "kinds": failures},
    }


def markdown(result: dict, summary: dict) -> str:
    """The summary as markdown tables."""
    head = "| | objects | chosen | random | mean | mode | oracle | spread (cm, median) | spread (deg, median) |"
    line = "|---|---|---|---|---|---|---|---|---|"

    def row(label: str, b: dict) -> str:
        vals = " | ".join(f"{b[r]:.1f}" for r in RULES)
        return f"| {label} | {b['objects']} | {vals} | {b['spread_cm']:.2f} | {b['spread_deg']:.2f} |"

    lines = [f"bundle `{result['bundle']}`, data `{result['data']}`, {result['samples']} proposals, "
             f"steps {result['steps'] or 'spec default'}, eta {result['eta'] if result['eta'] is not None else 'spec default'}",
             "", "IoU3D (%) by selection rule", "", head, line, row("all", summary["all"])]
    lines += [row(f"group {g}", b) for g, b in summary["groups"].items()]
    lines += ["", "By category", "", head, line] + [row(c, b) for c, b in summary["categories"].items()]
    lines += ["", "Spearman rank correlation with the error 1 - IoU3D (chosen box), across objects", "",
              "| measure | rho |", "|---|---|"]
    lines += [f"| {k} | {v:+.3f} |" for k, v in summary["spearman_error"].items()]
    f = summary["failures"]
    lines += ["", f"Failures (chosen IoU3D < 0.25): {f['chosen below 0.25']} of {f['of objects']} objects; an "
              "object can be of several kinds", "", "| kind | objects | chosen | oracle |", "|---|---|---|---|"]
    lines += [f"| {k} | {v['objects']} | {v['chosen']:.1f} | {v['oracle']:.1f} |"
              for k, v in sorted(f["kinds"].items(), key=lambda kv: -kv[1]["objects"])]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--bundle", type=Path, default=None)
    parser.add_argument("--samples", type=int, default=10)
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--eta", type=float, default=None)
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--out", type=Path, default=None, help="Folder for summary.json and summary.md.")
    args = parser.parse_args()
    result = evaluate(args.data, args.bundle, args.samples, args.steps, args.eta, args.limit)
    summary = summarise(result)
    text = markdown(result, summary)
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "summary.json").write_text(json.dumps({**{k: v for k, v in result.items() if k != "objects"},
                                                           **summary}, indent=2) + "\n", encoding="utf-8")
        (args.out / "summary.md").write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()

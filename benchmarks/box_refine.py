"""The refinement of tight 2D boxes (spec ``sampling.refine``) under other dead zones and weights: IoU3D with the GT
boxes and with the paper's box noise, per setting, on the first images of a split.

Each variant is ``CENTER_WEIGHT:CENTER_DEADZONE:CENTER_DEADZONE_PX:SIZE_DEADZONE[:PASSES]`` (``none``: no
refinement; PASSES, the number of refinement passes, default 1), run with the bundle's graphs and its fitted
``tight_over_projected``::

    python benchmarks/box_refine.py --data data/synth/test.json --limit 100 \\
        --variants none,0.5:0.05:2:0.2,0.5:0:0:1000,0.5:0.05:0:0.2,1:0.05:2:0.2,0.5:0.05:2:0.1
    python benchmarks/box_refine.py --data data/synth/test.json --limit 1000 \\
        --variants 0.5:0.05:2:0.2,0.5:0.05:2:0.2:2
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from catfree3d.box_noise import BoxNoise
from catfree3d.evaluation.evaluate import load_eval_data
from catfree3d.evaluation.model_method import ModelMethod
from catfree3d.evaluation.runner import Setting, run_settings
from catfree3d.evaluation.scores import score, summarize
from catfree3d.models_spec import RefineSpec
from catfree3d.runtime.bundle import Bundle, default_bundle_path
from catfree3d.runtime.pipeline import OrtEngine
from catfree3d.runtime.sampler import Sampler


def variant_sampler(bundle: Bundle, engine: OrtEngine, variant: str) -> Sampler:
    """The bundle's sampler with the refinement ``variant`` (see the module docstring)."""
    if variant == "none":
        return Sampler(engine, bundle.spec, refine=False)
    fitted = bundle.spec.sampling.refine
    if fitted is None:
        raise SystemExit("the bundle's spec has no sampling.refine (no fitted tight_over_projected)")
    weight, dead, dead_px, size, *passes = (float(v) for v in variant.split(":"))
    refine = RefineSpec(weight, dead, dead_px, size, fitted.tight_over_projected, int(passes[0]) if passes else 1)
    spec = replace(bundle.spec, sampling=replace(bundle.spec.sampling, refine=refine))
    return Sampler(engine, spec, refine=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--bundle", type=Path, default=None)
    parser.add_argument("--limit", type=int, default=100)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--variants", default="none,0.5:0.05:2:0.2")
    args = parser.parse_args()
    bundle = Bundle.load(args.bundle or default_bundle_path())
    engine = OrtEngine(bundle, None, args.threads)
    seeds = tuple(range(args.seeds))
    variants = args.variants.split(",")
    settings = [Setting(f"{v}|{noise.label()}", ModelMethod(variant_sampler(bundle, engine, v)), seeds, box_noise=noise)
                for v in variants for noise in (BoxNoise(), BoxNoise(0.05, 0.05))]
    results = run_settings(load_eval_data(args.data, None), settings, limit=args.limit)
    print(f"{args.data} (first {args.limit} images, {args.seeds} seed(s)): IoU3D % all, GT boxes / box noise 0.05, 0.05")
    print("| variant (weight:dead zone:dead zone px:size dead zone[:passes]) | GT boxes | box noise | drop |")
    print("|---|---|---|---|")
    for v in variants:
        clean, noisy = (100 * summarize(pred, score(pred, with_giou=False), with_ap=False)["average"]["all"]["iou3d"]
                        for pred in (results[f"{v}|{n.label()}"] for n in (BoxNoise(), BoxNoise(0.05, 0.05))))
        print(f"| {v} | {clean:.1f} | {noisy:.1f} | {noisy - clean:.1f} |")


if __name__ == "__main__":
    main()

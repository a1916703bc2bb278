"""``catfree3d eval --suite paper``: our counterparts of the paper's tables, beside its published numbers.

Settings (all prompted with GT 2D boxes and GT depth, as the paper's Sec. 5.1):

- ``unprojection``: the Sec. 5.2 baseline; ``model``: the bundle at its defaults (spec sampling: 10 proposals,
  1 DDIM step) over ``seeds`` seeds (Tables 2, 5, 7, 8); ``regress`` when ``--regress-bundle`` is given.
- Table 4b (DDIM steps 3 and 5), 4c (N_eval 1 and 100) and 6 (box noise, :mod:`catfree3d.box_noise`):
  ``ablation_seeds`` seeds each; their 1-step / N_eval 10 / noise-free rows are the main run restricted to the
  same first ``ablation_seeds`` seeds (seed k draws the same noise in every setting), so rows compare like with
  like.

Speed: one backbone pass per image for all settings (features cached per image), one prompt-encoder pass per
distinct prompt set, all objects of an image batched. The paper's numbers (SUN RGB-D, Swin backbone) are a
reference for the trends, not a target: our benchmark, data and model differ. The published numbers, the report
and its figure are :mod:`catfree3d.evaluation.paper_report`'s.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

from catfree3d.atomic import write_text_atomic
from catfree3d.box_noise import BoxNoise
from catfree3d.errors import InputError
from catfree3d.evaluation import plots
from catfree3d.evaluation.evaluate import display_path, load_eval_data
from catfree3d.evaluation.methods import UnprojectionMethod
from catfree3d.evaluation.paper_report import NOISE_LEVELS, PROPOSALS, STEPS, claims, suite_figure, suite_report
from catfree3d.evaluation.report import write_json
from catfree3d.evaluation.runner import Predictions, Progress, Setting, run_settings
from catfree3d.evaluation.scores import Scores, score, summarize

@dataclass(frozen=True)
class SuiteConfig:
    """Options of ``catfree3d eval --suite paper`` (see the module docstring)."""

    data: Path
    out: Path
    bundle: Path | None = None
    regress_bundle: Path | None = None
    scale_bundles: tuple[Path, ...] = ()
    seeds: int = 10
    ablation_seeds: int = 3
    limit: int | None = None
    image_root: Path | None = None
    threads: int | None = None

    def __post_init__(self) -> None:
        if self.seeds < 1 or not 1 <= self.ablation_seeds <= self.seeds:
            raise InputError(f"--seeds / --ablation-seeds: need 1 <= ablation seeds <= seeds, got "
                             f"{self.ablation_seeds} and {self.seeds}")
        if self.limit is not None and self.limit < 1:
            raise InputError(f"--limit: must be >= 1, got {self.limit}")


def suite_settings(config: SuiteConfig, pipeline, regress_pipeline=None, scale_pipelines=()) -> list[Setting]:
    """The settings the suite runs (names are the keys of its ``metrics.json``); ``scale_pipelines`` are the
    bundles trained with other signal scales (Table 4a), named ``scale=<s>`` by their spec's scale."""
    from catfree3d.evaluation.model_method import ModelMethod

    main = ModelMethod(pipeline)
    seeds, ablation = tuple(range(config.seeds)), tuple(range(config.ablation_seeds))
    settings = [Setting("unprojection", UnprojectionMethod(), seeds), Setting("model", main, seeds)]
    if regress_pipeline is not None:
        settings.append(Setting("regress", ModelMethod(regress_pipeline, name="regress"), seeds))
    settings += [Setting(f"steps={s}", ModelMethod(pipeline, steps=s), ablation) for s in STEPS if s != main.steps]
    settings += [Setting(f"samples={p}", ModelMethod(pipeline, samples=p), ablation)
                 for p in PROPOSALS if p != main.samples]
    settings += [Setting(f"noise={s:.2f},{t:.2f}", main, ablation, BoxNoise(s, t))
                 for s, t in NOISE_LEVELS if (s, t) != (0.0, 0.0)]
    settings += [Setting(f"scale={p.spec.box_params.scale:g}", ModelMethod(p, name="model"), ablation)
                 for p in scale_pipelines]
    names = [st.name for st in settings]
    if len(set(names)) != len(names):
        raise InputError(f"--scale-bundle: two bundles share a signal scale ({', '.join(names)})")
    return settings


def _first_seeds(pred: Predictions, scores: Scores, k: int) -> tuple[Predictions, Scores]:
    pred = dataclasses.replace(pred, seeds=pred.seeds[:k], corners=pred.corners[:k], confidence=pred.confidence[:k])
    giou = None if scores.giou3d is None else scores.giou3d[:k]
    return pred, Scores(scores.iou3d[:k], scores.nhd[:k], giou)


def run_paper_suite(config: SuiteConfig, progress: Progress | None = None) -> dict:
    """Run the suite, write ``README.md``, ``metrics.json`` and figures to ``config.out``; returns a short summary.
    ``progress(done, total)`` is told after each image."""
    from catfree3d.evaluation.model_method import ModelMethod, load_pipeline

    dataset = load_eval_data(config.data, config.image_root)
    pipeline, bundle_name = load_pipeline(config.bundle, config.threads)
    regress = load_pipeline(config.regress_bundle, config.threads)[0] if config.regress_bundle else None
    scaled = [load_pipeline(b, config.threads)[0] for b in config.scale_bundles]
    settings = suite_settings(config, pipeline, regress, scaled)
    start = time.perf_counter()
    preds = run_settings(dataset, settings, config.limit, progress)
    run_seconds = time.perf_counter() - start
    full = {"unprojection", "model", "regress"}
    summaries, scored = {}, {}
    for name, pred in preds.items():
        if not pred.categories:
            raise InputError(f"{config.data}: no evaluated objects (all images empty or every object ignored)")
        s = score(pred, with_giou=name in full)
        scored[name] = (pred, s)
        summaries[name] = summarize(pred, s, with_ap=name in full)
    main = ModelMethod(pipeline)
    base_pred, base_scores = _first_seeds(*scored["model"], config.ablation_seeds)
    base = summarize(base_pred, base_scores, with_ap=False)
    for alias in (f"steps={main.steps}", f"samples={main.samples}", "noise=0.00,0.00"):
        summaries[alias] = dict(base, setting=alias)
    seconds = time.perf_counter() - start
    images = dataset.images if config.limit is None else dataset.images[: config.limit]
    meta = {
        "data": display_path(config.data),
        "bundle": bundle_name,
        "regress_bundle": config.regress_bundle.name if config.regress_bundle else None,
        "scale_bundles": [b.name for b in config.scale_bundles],
        "n_images": len(images),
        "n_ignored": sum(1 for im in images for obj in im.objects if obj.ignore),
        "seeds": config.seeds,
        "ablation_seeds": config.ablation_seeds,
        "defaults": {"samples": main.samples, "steps": main.steps},
        "seconds_inference": run_seconds,
        "seconds_total": seconds,
        "seconds_per_100_images": 100.0 * seconds / max(len(images), 1),
        "seconds_per_setting": {name: pred.seconds for name, pred in preds.items()},
    }
    out = config.out
    out.mkdir(parents=True, exist_ok=True)
    model_pred, model_scores = scored["model"]
    plots.per_category_bars(summaries["model"], out / "per_category.png")
    plots.histograms(model_pred, model_scores, out / "histograms.png")
    plots.gallery(model_pred, model_scores, {im.id: im for im in images}, out / "gallery.png")
    suite_figure(summaries, out / "ablations.png")
    write_json(out / "metrics.json", {"meta": meta, "results": summaries})
    write_text_atomic(out / "README.md", suite_report(summaries, meta, config))
    return {"seconds": seconds, "seconds_per_100_images": meta["seconds_per_100_images"],
            "claims": claims(summaries, main.samples)}

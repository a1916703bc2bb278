"""The paper suite's report (``catfree3d eval --suite paper``, :mod:`catfree3d.evaluation.paper_tables`): the
paper's published numbers, the grids of its ablation tables, the claims tested on our numbers, the Markdown
report beside the paper's tables and the ablation figure.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from catfree3d.evaluation import plots
from catfree3d.evaluation.evaluate import display_path
from catfree3d.evaluation.report import fmt, md_table

if TYPE_CHECKING:
    from catfree3d.evaluation.paper_tables import SuiteConfig

# The paper's published numbers (3DV 2025; SUN RGB-D test set, GT 2D boxes + GT depth; IoU in %).
#: Table 2: novel categories, IoU (%).
PAPER_TABLE2 = {
    "Unprojection": {"sofa": 28.2, "table": 27.1, "cabinet": 28.6, "toilet": 25.6, "bathtub": 23.9, "door": 23.6,
                     "oven": 37.2, "avg.": 27.7},
    "Ours": {"sofa": 56.4, "table": 56.8, "cabinet": 53.0, "toilet": 61.3, "bathtub": 46.7, "door": 27.7,
             "oven": 62.1, "avg.": 52.0},
}
#: Table 4a: signal scale s -> (IoU %, NHD).
PAPER_SNR = {1.0: (57.2, 0.195), 2.0: (59.8, 0.177), 3.0: (59.7, 0.178)}
#: Table 4b: DDIM steps -> (IoU %, NHD).
PAPER_STEPS = {1: (61.19, 0.1153), 3: (61.23, 0.1150), 5: (61.28, 0.1147)}
#: Table 4c: N_train -> {N_eval: IoU %}.
PAPER_PROPOSALS = {1: {1: 58.1, 10: 60.2, 100: 60.2}, 10: {1: 60.9, 10: 61.2, 100: 61.2},
                   100: {1: 61.2, 10: 61.4, 100: 61.4}}
#: Table 5 (supplementary): IoU (%) and NHD over 10 seeds: mean, max, min, std (std of IoU as a fraction).
PAPER_RANDOMNESS = {"iou3d": (61.38, 61.46, 61.24, 6.4e-4), "nhd": (0.1140, 0.1146, 0.1133, 3.9e-4)}
#: Table 6 (supplementary): (sigma_scale, sigma_trans) -> (IoU %, NHD).
PAPER_NOISE = {(0.0, 0.0): (61.4, 0.114), (0.05, 0.0): (59.9, 0.120), (0.0, 0.05): (56.1, 0.132),
               (0.05, 0.05): (55.2, 0.135), (0.10, 0.10): (46.1, 0.174)}
#: Tables 7 and 8 (supplementary), row "Ours*" (GT depth): per-category IoU (%) and NHD.
PAPER_PER_CATEGORY = {
    "table": (63.1, 0.114), "bed": (64.3, 0.107), "sofa": (64.8, 0.101), "bathtub": (56.7, 0.120),
    "sink": (62.6, 0.114), "shelves": (44.0, 0.161), "cabinet": (56.5, 0.127), "fridge": (62.2, 0.111),
    "chair": (70.3, 0.093), "toilet": (68.9, 0.090), "avg.": (61.4, 0.114),
}

STEPS = (1, 3, 5)
PROPOSALS = (1, 10, 100)
NOISE_LEVELS = ((0.0, 0.0), (0.05, 0.0), (0.0, 0.05), (0.05, 0.05), (0.10, 0.10))
SIGNAL_SCALES = (1.0, 2.0, 3.0)


def _avg(summary: dict, group: str, metric: str) -> float | None:
    return summary["average"].get(group, {}).get(metric)


def claims(summaries: dict, samples: int) -> dict[str, dict]:
    """The paper's claims tested on our numbers: {claim: {held: bool | None, evidence: str}} (None: not measured).

    Each compares two category-averaged IoU3D values; the evidence gives both, their difference and, for scale,
    the main run's std over seeds. ``samples`` is the bundle's default N_eval.
    """
    seed_std = 100.0 * summaries["model"]["randomness"]["iou3d"]["std"]

    def iou(name: str, group: str = "all") -> float | None:
        return _avg(summaries[name], group, "iou3d")

    def verdict(label_a: str, a: float, label_b: str, b: float) -> dict:
        """Claim: b beats a (higher IoU3D)."""
        return {"held": b > a, "evidence": f"IoU3D {label_a} {fmt('iou3d', a)} vs {label_b} {fmt('iou3d', b)}: "
                                           f"{100.0 * (b - a):+.2f} points; std over seeds {seed_std:.2f} points"}

    group = "novel" if iou("model", "novel") is not None else "all"
    out = {
        "the diffusion model beats Unprojection on novel categories":
            verdict(f"({group}) Unprojection", iou("unprojection", group), "model", iou("model", group)),
        "more proposals with confidence selection beat one":
            verdict("N_eval=1", iou("samples=1"), f"N_eval={samples}", iou(f"samples={samples}")),
        "more DDIM steps help a little":
            verdict(f"{min(STEPS)} step", iou(f"steps={min(STEPS)}"), f"{max(STEPS)} steps", iou(f"steps={max(STEPS)}")),
    }
    if "scale=1" in summaries and "scale=2" in summaries:
        out["s = 2 beats s = 1"] = verdict("s=1", iou("scale=1"), "s=2", iou("scale=2"))
    else:
        out["s = 2 beats s = 1"] = {
            "held": None, "evidence": "needs a bundle trained per signal scale (--scale-bundle, docs/EVAL.md)"}
    out["translation noise hurts more than scale noise"] = verdict(
        "sigma_trans 0.05", iou("noise=0.00,0.05"), "sigma_scale 0.05", iou("noise=0.05,0.00"))
    return out


def _table2(summaries: dict) -> list[str]:
    methods = [n for n in ("unprojection", "model", "regress") if n in summaries]
    cats = summaries["model"]["per_category"]
    novel = [c for c, v in cats.items() if v["group"] == "novel"]
    group = "novel"
    lines = ["## Table 2: novel categories vs Unprojection (IoU3D %)", ""]
    if not novel:
        novel, group = list(cats), "all"
        lines += ["The data marks no category as novel: all categories are shown.", ""]
    headers = ["method"] + novel + [f"avg. ({group})", "avg. (seen)", f"NHD avg. ({group})"]
    rows = [[n] + [fmt("iou3d", summaries[n]["per_category"][c].get("iou3d")) for c in novel]
            + [fmt("iou3d", _avg(summaries[n], group, "iou3d")), fmt("iou3d", _avg(summaries[n], "seen", "iou3d")),
               fmt("nhd", _avg(summaries[n], group, "nhd"))] for n in methods]
    lines += [md_table(headers, rows), "", "Paper (SUN RGB-D, 7 novel categories, trained on 31):", ""]
    pcats = list(PAPER_TABLE2["Ours"])
    lines += [md_table(["method"] + pcats, [[n] + [f"{v[c]:.1f}" for c in pcats] for n, v in PAPER_TABLE2.items()])]
    return lines + [""]


def _ablation_rows(summaries: dict, names: list[str]) -> list[list[str]]:
    return [[fmt("iou3d", _avg(summaries[n], "all", "iou3d")), fmt("nhd", _avg(summaries[n], "all", "nhd"))]
            for n in names]


def suite_report(summaries: dict, meta: dict, config: SuiteConfig) -> str:
    """The Markdown report of the suite: every table beside the paper's, and the claims that held or not."""
    ab = meta["ablation_seeds"]
    cmd = (f"catfree3d eval --suite paper --data {meta['data']} --bundle {meta['bundle']}"
           + (f" --regress-bundle {meta['regress_bundle']}" if meta["regress_bundle"] else "")
           + "".join(f" --scale-bundle {b}" for b in meta["scale_bundles"])
           + f" --seeds {meta['seeds']} --ablation-seeds {ab}"
           + (f" --limit {config.limit}" if config.limit else "") + f" --out {display_path(config.out)}")
    model = summaries["model"]
    lines = [
        "# The paper's tables on our benchmark",
        "",
        f"Produced by `{cmd}`.",
        "",
        f"Data: `{meta['data']}`, {meta['n_images']} images, {model['n_objects']} evaluated objects "
        f"({meta['n_ignored']} ignored by Omni3D's test-time rules). Bundle `{meta['bundle']}` at its defaults: "
        f"{meta['defaults']['samples']} proposals, {meta['defaults']['steps']} DDIM step(s). Prompts: GT 2D boxes "
        f"and GT depth. Main rows average {meta['seeds']} seeds; ablation rows {ab} seeds (their reference row is "
        f"the main run's first {ab} seeds). Time: {meta['seconds_total']:.1f} s in all, "
        f"{meta['seconds_per_100_images']:.1f} s per 100 images.",
        "",
        "IoU3D in %, NHD as a fraction of the GT diagonal; averages over categories (the paper's average). The",
        "paper's numbers are SUN RGB-D with a Swin backbone: compare trends, not values.",
        "",
    ]
    lines += _table2(summaries)

    scales = sorted((float(n.split("=")[1]), n) for n in summaries if n.startswith("scale="))
    lines += ["## Table 4a: signal scale s (one trained bundle per s)", ""]
    if scales:
        rows = [[f"{sc:g}"] + _ablation_rows(summaries, [n])[0]
                + ([f"{PAPER_SNR[sc][0]:.1f}", f"{PAPER_SNR[sc][1]:.3f}"] if sc in PAPER_SNR else ["-", "-"])
                for sc, n in scales]
        lines += [md_table(["s", "IoU3D (%)", "NHD", "paper IoU3D (%)", "paper NHD"], rows), "",
                  f"Bundles {', '.join(meta['scale_bundles'])}, {ab} seeds each.", ""]
    else:
        lines += ["Each s is a separately trained model: train and export one bundle per s "
                  "(`catfree3d train --scale S`, `catfree3d export`) and pass them with `--scale-bundle` "
                  "(docs/EVAL.md gives the commands). The paper's numbers:", "",
                  md_table(["s", "paper IoU3D (%)", "paper NHD"],
                           [[f"{sc:g}", f"{v[0]:.1f}", f"{v[1]:.3f}"] for sc, v in PAPER_SNR.items()]), ""]

    names = [f"steps={s}" for s in STEPS]
    rows = [[s] + r + [f"{PAPER_STEPS[s][0]:.2f}", f"{PAPER_STEPS[s][1]:.4f}"]
            for s, r in zip(STEPS, _ablation_rows(summaries, names))]
    lines += ["## Table 4b: DDIM steps", "",
              md_table(["steps", "IoU3D (%)", "NHD", "paper IoU3D (%)", "paper NHD"], rows), ""]

    names = [f"samples={p}" for p in PROPOSALS]
    ours = _ablation_rows(summaries, names)
    rows = [["ours (IoU3D %)"] + [r[0] for r in ours], ["ours (NHD)"] + [r[1] for r in ours]]
    rows += [[f"paper N_train={n} (IoU3D %)"] + [f"{v[p]:.1f}" for p in PROPOSALS] for n, v in PAPER_PROPOSALS.items()]
    lines += ["## Table 4c: proposals per object N_eval (most confident kept)", "",
              md_table(["", *[f"N_eval={p}" for p in PROPOSALS]], rows),
              "", "N_train is fixed by our training run (one checkpoint), so only the N_eval axis is measured.", ""]

    r = model["randomness"]
    rows = []
    for metric, label, scale, digits in (("iou3d", "IoU3D (%)", 100.0, 2), ("nhd", "NHD", 1.0, 4)):
        st, p = r[metric], PAPER_RANDOMNESS[metric]
        rows.append([label] + [f"{scale * st[k]:.{digits}f}" for k in ("mean", "max", "min")] + [f"{st['std']:.2g}"]
                    + [f"{v:.{digits}f}" for v in p[:3]] + [f"{p[3]:.2g}"])
    lines += [f"## Table 5: randomness over {meta['seeds']} seeds", "",
              md_table(["", "mean", "max", "min", "std", "paper mean", "paper max", "paper min", "paper std"], rows),
              "", "std is over seeds of the category-averaged metric; for IoU as a fraction (the paper's units).", ""]

    names = [f"noise={s:.2f},{t:.2f}" for s, t in NOISE_LEVELS]
    rows = [[f"{s:.2f}", f"{t:.2f}"] + o + [f"{PAPER_NOISE[(s, t)][0]:.1f}", f"{PAPER_NOISE[(s, t)][1]:.3f}"]
            for (s, t), o in zip(NOISE_LEVELS, _ablation_rows(summaries, names))]
    lines += ["## Table 6: noise on the 2D box", "",
              md_table(["sigma_scale", "sigma_trans", "IoU3D (%)", "NHD", "paper IoU3D (%)", "paper NHD"], rows), "",
              "The supplementary's equations, read in image-normalised units: w' = w + N(0, sigma_scale^2), "
              "x' = x + N(0, sigma_trans^2 w) with x, w divided by the image width (y, h by the height); "
              "see catfree3d.box_noise. In these units a scale sigma is a larger perturbation than the "
              "same translation sigma for any box narrower than the image (0.05 W vs 0.05 sqrt(w/W) W).", ""]

    methods = [n for n in ("unprojection", "model", "regress") if n in summaries]
    cats = model["per_category"]
    headers = ["category", "group", "objects"] + [f"{n} IoU3D (%)" for n in methods] + [f"{n} NHD" for n in methods]
    rows = [[c, v["group"] or "-", v["n"]] + [fmt("iou3d", summaries[n]["per_category"][c].get("iou3d")) for n in methods]
            + [fmt("nhd", summaries[n]["per_category"][c].get("nhd")) for n in methods] for c, v in cats.items()]
    rows.append(["avg.", "", model["n_objects"]] + [fmt("iou3d", _avg(summaries[n], "all", "iou3d")) for n in methods]
                + [fmt("nhd", _avg(summaries[n], "all", "nhd")) for n in methods])
    pc = list(PAPER_PER_CATEGORY)
    lines += ["## Tables 7 and 8: per category", "", md_table(headers, rows), "",
              "Paper, row Ours* (GT depth, SUN RGB-D):", "",
              md_table(["", *pc], [["IoU3D (%)"] + [f"{PAPER_PER_CATEGORY[c][0]:.1f}" for c in pc],
                                   ["NHD"] + [f"{PAPER_PER_CATEGORY[c][1]:.3f}" for c in pc]]), ""]

    extra = [[n, fmt("giou3d", _avg(summaries[n], "all", "giou3d")), fmt("ap3d", summaries[n]["ap3d"]["mean"]),
              fmt("ap3d", summaries[n]["ap3d"]["per_threshold"][4]), fmt("ap3d", summaries[n]["ap3d"]["per_threshold"][9])]
             for n in methods]
    lines += ["## Extra: GIoU3D and AP3D", "", md_table(["method", "GIoU3D (%)", "AP3D (%)", "AP3D@0.25", "AP3D@0.50"],
                                                        extra), ""]

    lines += ["## Which of the paper's claims held here", ""]
    for claim, v in claims(summaries, meta["defaults"]["samples"]).items():
        verdict = "not measured" if v["held"] is None else ("held" if v["held"] else "did not hold")
        lines.append(f"- {claim}: **{verdict}** ({v['evidence']}).")
    per = meta["seconds_per_setting"]
    rows = [[name, f"{sec:.1f}", f"{100.0 * sec / max(meta['n_images'], 1):.1f}"] for name, sec in per.items()]
    lines += ["", "## Time per setting", "",
              "Seconds in each setting's predictions (the first model setting of an image also pays for its "
              "backbone pass; scoring and figures are the rest of the total).", "",
              md_table(["setting", "seconds", "per 100 images"], rows)]
    lines += ["", "## Figures", "", "![ablations](ablations.png)", "", "![per category](per_category.png)", "",
              "![histograms](histograms.png)", "", "![gallery](gallery.png)", ""]
    return "\n".join(lines)


def suite_figure(summaries: dict, path: Path) -> None:
    """IoU3D and NHD against DDIM steps, N_eval and box noise, one panel each (category averages)."""
    fig = plots.new_figure(12.0, 5.4)
    fig.set_layout_engine("constrained")
    panels = [
        ("DDIM steps", [str(s) for s in STEPS], [f"steps={s}" for s in STEPS]),
        ("proposals N_eval", [str(p) for p in PROPOSALS], [f"samples={p}" for p in PROPOSALS]),
        ("box noise (sigma_scale, sigma_trans)", [f"{s:.2f},{t:.2f}" for s, t in NOISE_LEVELS],
         [f"noise={s:.2f},{t:.2f}" for s, t in NOISE_LEVELS]),
    ]
    for k, (title, labels, names) in enumerate(panels):
        for row, (metric, label, scale, color) in enumerate(
            (("iou3d", "IoU3D (%)", 100.0, plots.GROUP_COLORS["seen"]), ("nhd", "NHD", 1.0, "#c53a32"))
        ):
            ax = fig.add_subplot(2, 3, row * 3 + k + 1)
            ax.plot(labels, [scale * _avg(summaries[n], "all", metric) for n in names], "o-", color=color)
            ax.set_ylabel(label)
            ax.set_title(title if row == 0 else "", fontsize=10)
            ax.tick_params(axis="x", labelsize=8)
            ax.grid(alpha=0.3)
    fig.suptitle("model ablations (category averages)", fontsize=10)
    plots.save_figure(fig, path)

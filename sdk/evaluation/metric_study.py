"""The metric study of the paper's Figure 3 and the thin-object example of its Figure 4.

IoU3D, GIoU3D and NHD of a reference box against copies translated, scaled and rotated by growing amounts and
against a small box moved inside a large one (the enclosing case), plus a scaled pair (both boxes scaled: every
metric unchanged), an aligned pair (IoU 1, GIoU 1, NHD 0) and a mirror-like thin box shifted a few centimetres
along its thin axis (IoU 0 while NHD stays small). Run it as a script::

    python -m catfree3d.evaluation.metric_study --out docs/figures/metric_study.png

It prints the single-pair values as JSON and writes the figure.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from catfree3d.runtime.geometry import box_corners

#: The reference box of the sweeps: centre (0, 0, 5) m, dims [w, h, l] = [1, 1, 2] m, R = I.
REF_CENTER = np.array([0.0, 0.0, 5.0])
REF_DIMS = np.array([1.0, 1.0, 2.0])
#: The thin mirror-like box of Figure 4: 2 cm thick (w, on local z), 1.0 m tall, 0.6 m wide.
MIRROR_DIMS = np.array([0.02, 1.0, 0.6])
#: The mirror's shift (m) along its thin axis.
MIRROR_SHIFT = 0.05


def _rot_y(deg: float | np.ndarray) -> np.ndarray:
    a = np.deg2rad(np.asarray(deg, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 2], R[..., 1, 1], R[..., 2, 0], R[..., 2, 2] = c, s, 1.0, -s, c
    return R


def _metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, np.ndarray]:
    """IoU3D, GIoU3D and NHD of pred (K, 8, 3) against gt (K, 8, 3)."""
    from catfree3d.metrics import giou_3d, iou_3d, nhd

    return {"IoU": np.asarray(iou_3d(pred, gt)), "GIoU": np.asarray(giou_3d(pred, gt)), "NHD": np.asarray(nhd(pred, gt))}


def sweeps(n: int = 41) -> dict[str, tuple[str, np.ndarray, dict[str, np.ndarray]]]:
    """The four sweeps: {name: (x-axis label, x values (n,), {metric: (n,)})} against the reference box."""
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    ref = np.broadcast_to(box_corners(REF_CENTER, REF_DIMS, np.eye(3)), (n, 8, 3))
    shift = np.linspace(0.0, 4.0, n)  # along x, the 2 m length axis: no overlap beyond 2 m
    translated = box_corners(REF_CENTER + shift[:, None] * np.array([1.0, 0.0, 0.0]), np.broadcast_to(REF_DIMS, (n, 3)), eye)
    factor = np.geomspace(0.25, 4.0, n)
    scaled = box_corners(np.broadcast_to(REF_CENTER, (n, 3)), REF_DIMS * factor[:, None], eye)
    angle = np.linspace(0.0, 180.0, n)  # about the vertical (camera y) axis
    rotated = box_corners(np.broadcast_to(REF_CENTER, (n, 3)), np.broadcast_to(REF_DIMS, (n, 3)), _rot_y(angle))
    big_dims = REF_DIMS * 3.0
    offset = np.linspace(0.0, (big_dims[2] - REF_DIMS[2]) / 2.0, n)  # the small box slides to the big box's wall
    big = np.broadcast_to(box_corners(REF_CENTER, big_dims, np.eye(3)), (n, 8, 3))
    inner = box_corners(REF_CENTER + offset[:, None] * np.array([1.0, 0.0, 0.0]), np.broadcast_to(REF_DIMS, (n, 3)), eye)
    return {
        "translation": ("shift along the box length (m)", shift, _metrics(translated, ref)),
        "scaling": ("scale factor of the prediction", factor, _metrics(scaled, ref)),
        "rotation": ("rotation about the vertical axis (deg)", angle, _metrics(rotated, ref)),
        "enclosing": ("offset of a small prediction inside the GT box (m)", offset, _metrics(inner, big)),
    }


def pairs() -> dict[str, dict[str, float]]:
    """Single pairs: a translated pair, the same pair scaled x10 (scale invariance), an aligned pair, the mirror."""
    ref = box_corners(REF_CENTER, REF_DIMS, np.eye(3))
    moved = box_corners(REF_CENTER + np.array([0.5, 0.0, 0.2]), REF_DIMS, _rot_y(20.0))
    mirror = box_corners(np.array([0.0, 0.0, 3.0]), MIRROR_DIMS, np.eye(3))
    mirror_moved = box_corners(np.array([0.0, 0.0, 3.0 + MIRROR_SHIFT]), MIRROR_DIMS, np.eye(3))
    origin = np.zeros(3)
    cases = {
        "pair": (moved, ref),
        "pair scaled x10": (origin + 10.0 * moved, origin + 10.0 * ref),
        "aligned": (ref, ref),
        f"mirror shifted {100 * MIRROR_SHIFT:.0f} cm": (mirror_moved, mirror),
    }
    out = {}
    for name, (a, b) in cases.items():
        m = _metrics(a[None], b[None])
        out[name] = {k: float(v[0]) for k, v in m.items()}
    return out


def figure(path: Path) -> dict[str, dict[str, float]]:
    """Draw the study to ``path`` (PNG) and return the single-pair values."""
    from catfree3d.evaluation.plots import new_figure, save_figure

    style = {"IoU": ("#3b75af", "-", 3.5), "GIoU": ("#519e3e", "--", 2.0), "NHD": ("#c53a32", "-", 2.0)}
    fig = new_figure(13.0, 7.8)
    fig.set_layout_engine("constrained")
    for k, (name, (xlabel, x, values)) in enumerate(sweeps().items()):
        ax = fig.add_subplot(2, 3, k + 1)
        for metric, v in values.items():
            color, line, width = style[metric]
            ax.plot(x, v, color=color, linestyle=line, linewidth=width, label=metric)
        if name == "scaling":
            ax.set_xscale("log")
            ticks = [0.25, 0.5, 1.0, 2.0, 4.0]
            ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
            ax.minorticks_off()
        ax.set_title(f"({'abcd'[k]}) {name}", fontsize=10)
        ax.set_xlabel(xlabel, fontsize=9)
        ax.axhline(0.0, color="k", linewidth=0.5)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    single = pairs()
    ax = fig.add_subplot(2, 3, 5)
    ref, shifted = np.array([0.0, 3.0]), np.array([0.0, 3.0 + MIRROR_SHIFT])
    for c, label, color in ((ref, "GT", "#519e3e"), (shifted, "prediction", "#c53a32")):
        l, w = MIRROR_DIMS[2], MIRROR_DIMS[0]
        xs = c[0] + np.array([-l, l, l, -l, -l]) / 2
        zs = c[1] + np.array([-w, -w, w, w, -w]) / 2
        ax.fill(xs, zs, alpha=0.5, color=color, label=label)
    m = single[f"mirror shifted {100 * MIRROR_SHIFT:.0f} cm"]
    ax.set_title(
        f"(e) thin mirror ({100 * MIRROR_DIMS[0]:.0f} cm thick) shifted {100 * MIRROR_SHIFT:.0f} cm\n"
        f"IoU {m['IoU']:.2f}   GIoU {m['GIoU']:.2f}   NHD {m['NHD']:.3f}", fontsize=10)
    ax.set_xlabel("x (m), top view", fontsize=9)
    ax.set_ylabel("z (m)", fontsize=9)
    ax.set_aspect("equal")
    ax.set_ylim(2.9, 3.15)
    ax.legend(fontsize=8, loc="upper right")
    ax = fig.add_subplot(2, 3, 6)
    ax.axis("off")
    rows = [[name] + [f"{v[k]:.3f}" for k in ("IoU", "GIoU", "NHD")] for name, v in single.items()]
    table = ax.table(cellText=rows, colLabels=["case", "IoU", "GIoU", "NHD"], loc="center", cellLoc="center",
                     colWidths=[0.46, 0.18, 0.18, 0.18])
    table.auto_set_font_size(False)
    table.set_fontsize(9)
    table.scale(1.0, 1.6)
    ax.set_title("(f) single pairs: a pair, the same scaled x10 (scale invariance),\nan aligned pair, the mirror",
                 fontsize=10)
    fig.suptitle(
        "IoU3D, GIoU3D and NHD of a [w,h,l] = [1,1,2] m box against transformed copies (paper Fig. 3 and 4)",
        fontsize=11,
    )
    save_figure(fig, path)
    return single


def main(argv: list[str] | None = None) -> None:
    """Command-line entry: ``--out PNG`` (default docs/figures/metric_study.png)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/figures/metric_study.png"))
    args = parser.parse_args(argv)
    print(json.dumps(figure(args.out), indent=2))


if __name__ == "__main__":
    main()

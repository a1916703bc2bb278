"""The training-curve picture: smoothed loss and validation IoU3D / NHD against the step, from ``log.jsonl``."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from catfree3d.atomic import write_bytes_atomic


def plot_curves(log_path: Path, png_path: Path) -> None:
    """PNG of the training loss (smoothed) and the validation IoU3D / NHD against step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in log_path.read_text(encoding="utf-8").splitlines() if line.strip()]
    train = [r for r in rows if "loss" in r]
    val = [r for r in rows if "val_iou" in r]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    if train:
        steps = np.array([r["step"] for r in train])
        for key, label in (("loss", "loss"), ("chamfer", "chamfer / diag (last stage)")):
            y = np.array([r[key] for r in train])
            k = max(1, len(y) // 50)
            axes[0].plot(steps[: len(y) - k + 1], np.convolve(y, np.ones(k) / k, mode="valid"), label=label)
        axes[0].set_yscale("log")
        axes[0].legend()
    if val:
        vs = [r["step"] for r in val]
        axes[1].plot(vs, [r["val_iou"] for r in val], "o-")
        axes[2].plot(vs, [r["val_nhd"] for r in val], "o-")
    for ax, title in zip(axes, ("train loss", "val IoU3D (%)", "val NHD")):
        ax.set_title(title)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes_atomic(png_path, buf.getvalue())

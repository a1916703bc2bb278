"""The scaling plot: onnxruntime latency against objects, proposals, DDIM steps and backbone input size."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from catfree3d.atomic import write_bytes_atomic

#: Panels: scaling axis -> x label.
AXES = {"objects": "objects per image", "samples": "proposals per object", "steps": "DDIM steps",
        "input_size": "backbone input long side (px)"}
#: Lines per panel: stage summary name -> legend label.
SERIES = {"total": "end to end", "backbone": "backbone", "prompt_encoder": "prompt encoder",
          "denoise": "denoise (all steps)", "glue": "numpy glue"}


def plot_scaling(report: dict[str, Any], path: Path) -> None:
    """Four panels of median ms (p90 shaded for end to end) from ``report["scaling"]``, written as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scaling = report["scaling"]
    fig, axes = plt.subplots(1, len(AXES), figsize=(13, 3.2), constrained_layout=True)
    for ax, (axis, label) in zip(axes, AXES.items()):
        points = scaling[axis]
        x = [p["value"] for p in points]
        for key, name in SERIES.items():
            ax.plot(x, [p["stages"][key]["median_ms"] for p in points], marker="o", ms=3, label=name,
                    lw=2 if key == "total" else 1)
        ax.fill_between(x, [p["stages"]["total"]["median_ms"] for p in points],
                        [p["stages"]["total"]["p90_ms"] for p in points], alpha=0.2)
        ax.set_xlabel(label)
        ax.set_ylabel("ms (median; p90 shaded)")
        ax.grid(alpha=0.3)
    base = scaling["objects"][0]
    axes[0].legend(fontsize=7)
    fig.suptitle(f"catfree3d onnxruntime latency, {scaling['threads']} thread(s); base: 5 objects, "
                 f"{base['samples']} proposals, 1 step, {report['bundle']['letterbox_long_side']} px input",
                 fontsize=9)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=72)
    plt.close(fig)
    write_bytes_atomic(path, buffer.getvalue())

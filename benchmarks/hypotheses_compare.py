"""One table of several bundles' hypothesis summaries (``benchmarks/hypotheses.py --out ROOT/RUN/SPLIT/SETTING``).

Reads every ``ROOT/<run>/<split>/<setting>/summary.json`` and prints, per split, a Markdown row per run and setting:
IoU3D (%) of the chosen (min-mu), random, mean, mode and oracle (best-of-P) proposals, the median spread and the
Spearman rank correlation of the spread (m / box diagonal) with the error.

    python benchmarks/hypotheses_compare.py runs/h16
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

RULES = ("chosen", "random", "mean", "mode", "oracle")


def rows(root: Path) -> dict[str, list[str]]:
    """Markdown rows by split."""
    out: dict[str, list[str]] = {}
    for path in sorted(root.glob("*/*/*/summary.json")):
        run, split, setting = path.parts[-4:-1]
        s = json.loads(path.read_text(encoding="utf-8"))
        a = s["all"]
        vals = " | ".join(f"{a[r]:.1f}" for r in RULES)
        rho = s["spearman_error"]["spread_m / diagonal"]
        out.setdefault(split, []).append(
            f"| {run} | {setting} | {a['objects']} | {vals} | {a['oracle'] - a['chosen']:+.1f} | "
            f"{a['chosen'] - a['random']:+.1f} | {a['spread_cm']:.1f} | {rho:+.2f} |")
    return out


def main() -> None:
    root = Path(sys.argv[1])
    head = ("| run | sampling | objects | chosen | random | mean | mode | oracle | oracle - chosen | chosen - random | "
            "spread (cm) | rho(spread/diag, error) |")
    for split, lines in rows(root).items():
        print(f"\n{split}\n\n{head}\n" + "|---" * 12 + "|\n" + "\n".join(lines))


if __name__ == "__main__":
    main()

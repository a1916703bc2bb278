"""`catfree3d annotate` re-prediction speed after a slider move (target: < 50 ms server-side).

Opens the annotation session on the shipped example (examples/scene.jpg, boxes.json, K.json) and moves each
object's depth slider through ``--moves`` new positions (every one a new depth, so nothing comes from the cache).
Measures, per move, the server-side work of the preview request (``Session.box`` at the new depth: one detector
call on the object at three depths with all proposals, the alternatives and the adjustment) and the whole HTTP
round trip of ``POST /api/images/0/preview`` on loopback. Prints one JSON object: medians and 90th percentiles
in milliseconds. Usage: ``python benchmarks/annotate_speed.py [--moves 40] [--threads 2]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _ms(values: list[float]) -> dict[str, float]:
    values = sorted(values)
    return {"median_ms": round(statistics.median(values) * 1e3, 2),
            "p90_ms": round(values[int(0.9 * (len(values) - 1))] * 1e3, 2), "n": len(values)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--moves", type=int, default=40, help="slider moves per object")
    parser.add_argument("--threads", type=int, default=2, help="onnxruntime threads")
    args = parser.parse_args()

    from catfree3d.annotate.edits import slider_depth, slider_position
    from catfree3d.annotate.load import Inputs
    from catfree3d.annotate.serve import AppServer, open_session

    ex = ROOT / "examples"
    with tempfile.TemporaryDirectory() as tmp:
        opened = open_session(Inputs(images=[str(ex / "scene.jpg")], boxes=ex / "boxes.json", K_file=ex / "K.json"),
                              Path(tmp) / "labels.json", threads=args.threads)
        session = opened.session
        session.visit(0)
        objects = session.images[0].objects
        server_side, round_trip = [], []
        for o in objects:  # warm-up and the per-object start position
            session.box(0, o, depth=o.depth * 1.3)
        for o in objects:
            start = slider_position(o.depth)
            for k in range(1, args.moves + 1):
                t = time.perf_counter()
                session.box(0, o, depth=slider_depth(start + k))
                server_side.append(time.perf_counter() - t)
        server = AppServer(opened)
        url = server.start()
        try:
            for o in objects:
                start = slider_position(o.depth)
                for k in range(1, args.moves + 1):
                    body = json.dumps({"id": o.id, "depth": slider_depth(start - k)}).encode()
                    req = urllib.request.Request(f"{url}api/images/0/preview", data=body, method="POST",
                                                 headers={"Content-Type": "application/json"})
                    t = time.perf_counter()
                    with urllib.request.urlopen(req, timeout=30) as res:
                        res.read()
                    round_trip.append(time.perf_counter() - t)
        finally:
            server.stop()
            opened.lock.close()
    print(json.dumps({"image": "examples/scene.jpg", "objects": len(objects), "threads": args.threads,
                      "samples": session.predictor.samples, "server_side": _ms(server_side),
                      "http_round_trip": _ms(round_trip), "target_ms": 50}))


if __name__ == "__main__":
    main()

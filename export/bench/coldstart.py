"""Cold start in a fresh process: ``python -m catfree3d.export.bench.coldstart BUNDLE IMAGE_SIZE OBJECTS THREADS
MIRROR REFINE`` (MIRROR 1: with the mirrored view, 0: without; REFINE 1: with the refinement of tight boxes, 0:
without).

Prints one JSON object (seconds): ``import_s`` (importing the numpy + onnxruntime runtime), ``load_s`` (bundle
verification and session creation), ``first_predict_s`` (the first prediction, 10 proposals, 1 step by the
spec's defaults), ``total_s`` (their sum), and ``peak_rss_mb`` of this runtime-only process. Nothing beyond the
standard library is imported before the clock starts; the coordinator adds the interpreter's start-up by timing
the whole process.
"""

from __future__ import annotations

import json
import sys
import time


def main(argv: list[str] | None = None) -> int:
    """Measure and print the cold start (see the module docstring)."""
    bundle, image_size, objects, threads, mirror, refine = (sys.argv[1:] if argv is None else argv)[:6]
    start = time.perf_counter()
    from catfree3d.runtime.pipeline import Pipeline

    imported = time.perf_counter()
    pipeline = Pipeline(bundle, threads=int(threads), mirror=bool(int(mirror)), refine=bool(int(refine)))
    loaded = time.perf_counter()
    from catfree3d.export.bench.stages import make_scene

    scene = make_scene(int(image_size), int(objects))
    begin = time.perf_counter()
    pipeline.predict(scene.image, scene.boxes, scene.depths, scene.K)
    done = time.perf_counter()

    from catfree3d.export.bench.machine import peak_rss_mb

    print(json.dumps({"import_s": imported - start, "load_s": loaded - imported, "first_predict_s": done - begin,
                      "total_s": (imported - start) + (loaded - imported) + (done - begin),
                      "peak_rss_mb": peak_rss_mb()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

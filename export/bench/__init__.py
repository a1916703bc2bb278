"""``catfree3d bench``: latency of the numpy + onnxruntime pipeline, stage by stage, against torch eager.

Modules: :mod:`~catfree3d.export.bench.stages` (the pipeline cut into timed stages, onnxruntime and torch engines),
:mod:`~catfree3d.export.bench.worker` (one process per thread count), :mod:`~catfree3d.export.bench.coldstart` (a fresh
process's first prediction), :mod:`~catfree3d.export.bench.compute` (MAC count and matmul peak),
:mod:`~catfree3d.export.bench.machine` (CPU and library facts), :mod:`~catfree3d.export.bench.run` (the coordinator),
:mod:`~catfree3d.export.bench.report` (Markdown, latency targets, files), :mod:`~catfree3d.export.bench.plot` (the scaling plot).
Nothing is imported here: worker processes start with ``python -m catfree3d.export.bench.worker``.
"""

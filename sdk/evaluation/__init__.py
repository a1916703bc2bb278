"""Evaluation of 3D boxes prompted with GT 2D boxes and depths (``catfree3d eval``; docs/EVAL.md).

Modules: :mod:`~catfree3d.evaluation.context` (GT prompts per image, by the rule of :mod:`catfree3d.gt_prompts`;
the paper's 2D-box noise is :mod:`catfree3d.box_noise`, both shared with training),
:mod:`~catfree3d.evaluation.methods` (GT and Unprojection) and :mod:`~catfree3d.evaluation.model_method` (the
runtime pipeline), :mod:`~catfree3d.evaluation.runner` (settings x seeds over images),
:mod:`~catfree3d.evaluation.scores` (IoU3D / NHD / GIoU3D averages, randomness, AP3D),
:mod:`~catfree3d.evaluation.report` and :mod:`~catfree3d.evaluation.plots` (outputs),
:mod:`~catfree3d.evaluation.evaluate` (one run), :mod:`~catfree3d.evaluation.paper_tables` (the paper suite) and
:mod:`~catfree3d.evaluation.metric_study` (the paper's Figures 3 and 4). Nothing is imported here, so importing
the package stays cheap; scipy and matplotlib load only where they are used.
"""

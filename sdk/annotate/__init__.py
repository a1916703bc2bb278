"""``catfree3d annotate``: a local web app that turns 2D boxes into 3D labels with one depth slider.

The model predicts each object's 3D box from its 2D box and a depth; the annotator moves the depth, turns or
nudges the box, accepts or rejects it, and the labels are saved as Omni3D JSON. Modules: :mod:`.edits` (the
adjustments and their step sizes), :mod:`.session` (state, predictions, undo, revisions), :mod:`.labels` (the
labels file), :mod:`.load` (reading the command line's inputs), :mod:`.server` (the FastAPI app) and
:mod:`.serve` (starting it). Needs the ``annotate`` extra (FastAPI, uvicorn).
"""

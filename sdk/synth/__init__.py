"""Synthetic indoor scenes with exact 3D box ground truth, written in Omni3D format (``catfree3d synth``).

Modules: ``shapes`` (primitive parts and their meshes), ``materials`` (colour families), ``categories`` (named
categories and the seen / novel split), ``randobj`` (the procedural random-object family), ``scene`` (rooms,
cameras, placement), ``raster`` (numba z-buffer rasteriser), ``render`` (image, depth and ground truth) and
``writer`` (files and JSON). See docs/DATA.md.
"""

"""Synthetic scenes with exact 3D box ground truth, written in Omni3D format (``catfree3d synth``): rooms
(``--scene indoor``), streets (``--scene outdoor``) or both (``--scene mixed``: streets and dense rooms).

Modules: ``shapes`` (primitive parts and their meshes), ``materials`` (colour families), ``categories`` (named
indoor categories and the seen / novel split), ``outdoor_categories`` (street categories and the id order of all
categories), ``randobj`` (the procedural random-object family), ``scene`` (rooms, cameras, placement),
``outdoor`` (streets), ``look`` (photo-like image randomisation), ``raster`` (numba z-buffer rasteriser),
``render`` (image, depth and ground truth), ``writer`` (files and JSON) and ``stats`` (set statistics). See
docs/DATA.md.
"""

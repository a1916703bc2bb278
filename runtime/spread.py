"""How far an object's proposals scatter around its chosen box: an uncertainty in metres and in degrees.

Both measures are blind to a box's own symmetry: a box turned 180 deg about one of its axes is the same box, so
corners are matched nearest-first (an order-free Chamfer distance) and rotations are compared modulo the four
half-turns {I, Rx(pi), Ry(pi), Rz(pi)} of the object frame.
"""

from __future__ import annotations

import numpy as np

#: The object-frame half-turns that map a box onto itself (identity first), as the diagonals of their matrices.
HALF_TURNS = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]])


def corner_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Symmetric Chamfer distance (...,) m between corner sets a, b (..., 8, 3): the mean over both sets of each
    corner's distance to the nearest corner of the other."""
    diff = a[..., :, None, :] - b[..., None, :, :]  # (..., 8, 8, 3)
    d = np.sqrt(np.einsum("...k,...k->...", diff, diff))
    return 0.5 * (d.min(axis=-1).mean(axis=-1) + d.min(axis=-2).mean(axis=-1))


def rotation_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation angle (...,) degrees taking rotation a to b (..., 3, 3) up to the box's half-turns."""
    diag = np.einsum("...ji,...ji->...i", a, b)  # the diagonal of a^T b, (..., 3)
    traces = diag @ HALF_TURNS.T  # trace(a^T b H) for each half-turn H = diag(h), (..., 4)
    cos = np.clip((traces.max(axis=-1) - 1.0) / 2.0, -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def proposal_spread(corners: np.ndarray, R: np.ndarray, proposal_corners: np.ndarray,
                    proposal_R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(spread_m (N,), spread_deg (N,)): the root-mean-square over an object's P proposals of their
    :func:`corner_distance` (m) and :func:`rotation_distance` (deg) from its chosen box.

    corners (N, 8, 3) m and R (N, 3, 3) of the chosen boxes; proposal_corners (N, P, 8, 3), proposal_R (N, P, 3, 3).
    Zero for a single proposal or when all proposals agree.
    """
    dm = corner_distance(corners[:, None], proposal_corners)
    dr = rotation_distance(R[:, None], proposal_R)
    return np.sqrt(np.mean(dm**2, axis=1)), np.sqrt(np.mean(dr**2, axis=1))

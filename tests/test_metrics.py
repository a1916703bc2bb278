"""catfree3d.metrics: IoU / GIoU against an independent scipy reference, invariances, NHD and Chamfer check values."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection
from scipy.spatial.transform import Rotation

from catfree3d.errors import InputError
from catfree3d.metrics import chamfer_l1, giou_3d, iou_3d, nhd, pairwise_iou_3d
from catfree3d.runtime.geometry import BOX_FACES, box_corners

# ---------------------------------------------------------------------------------------------------------------
# Independent slow reference: half-spaces from the corners' face triangles, scipy HalfspaceIntersection + hulls.


def _halfspaces(corners: np.ndarray) -> np.ndarray:
    """Rows [n, -n.p0] with n outward, from three corners of each face (no box fitting)."""
    centre = corners.mean(axis=0)
    rows = []
    for face in BOX_FACES:
        p0, p1, p2 = corners[face[0]], corners[face[1]], corners[face[2]]
        n = np.cross(p1 - p0, p2 - p0)
        n /= np.linalg.norm(n)
        if n @ (centre - p0) > 0:
            n = -n
        rows.append(np.r_[n, -n @ p0])
    return np.array(rows)


def _ref_volumes(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float, float]:
    """(V_a, V_b, V_intersection, V_hull) of two boxes, by scipy alone."""
    origin = np.concatenate([a, b]).mean(axis=0)
    a, b = a - origin, b - origin
    hs = np.concatenate([_halfspaces(a), _halfspaces(b)])
    A, c = hs[:, :3], -hs[:, 3]
    # Chebyshev centre: the deepest interior point of the intersection.
    lp = linprog(
        [0, 0, 0, -1], A_ub=np.c_[A, np.linalg.norm(A, axis=1)], b_ub=c, bounds=[(None, None)] * 3 + [(0, None)]
    )
    inter = 0.0
    if lp.status == 0 and lp.x[3] > 1e-9:
        inter = ConvexHull(HalfspaceIntersection(hs, lp.x[:3]).intersections).volume
    hull = ConvexHull(np.concatenate([a, b])).volume
    return ConvexHull(a).volume, ConvexHull(b).volume, inter, hull


def ref_iou_giou(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    va, vb, inter, hull = _ref_volumes(a, b)
    union = va + vb - inter
    return inter / union, inter / union - (hull - union) / hull


# ---------------------------------------------------------------------------------------------------------------
# Random pairs of every kind.


def _rot(rng: np.random.Generator, n: int) -> np.ndarray:
    return Rotation.random(n, random_state=rng).as_matrix()


def random_pairs(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n pairs of corner arrays (n, 8, 3) cycling through 7 kinds; returns (a, b, kind)."""
    kinds = np.arange(n) % 7
    ca = rng.uniform(-3, 3, (n, 3))
    da = rng.uniform(0.2, 3.0, (n, 3))
    Ra = _rot(rng, n)
    cb = ca + rng.uniform(-0.8, 0.8, (n, 3))
    db = rng.uniform(0.2, 3.0, (n, 3))
    Rb = _rot(rng, n)
    axis = rng.integers(0, 3, n)
    unit = np.eye(3)[axis]  # (n, 3) local axis
    half_a = da[:, [2, 1, 0]] / 2  # (l, h, w) / 2 on local x, y, z
    for i in range(n):
        k = kinds[i]
        if k == 1:  # nested: a small rotated box well inside A
            db[i] = da[i].min() * rng.uniform(0.1, 0.5, 3)
            cb[i] = ca[i] + Ra[i] @ (rng.uniform(-0.2, 0.2, 3) * half_a[i])
        elif k in (2, 3, 4):  # same frame, shifted along one local axis: coplanar faces
            Rb[i] = Ra[i]
            db[i] = da[i] * np.where(rng.random(3) < 0.5, 1.0, rng.uniform(0.3, 1.0, 3))
            half_b = db[i, [2, 1, 0]] / 2
            gap = {2: rng.uniform(-1, 1), 3: 1.0, 4: 0.0}[k]  # 3: touching face to face, 4: nested on a face
            offset = (half_a[i, axis[i]] - half_b[axis[i]]) * gap if k != 3 else half_a[i, axis[i]] + half_b[axis[i]]
            cb[i] = ca[i] + Ra[i] @ (unit[i] * offset * rng.choice([-1, 1]))
            if k == 3:  # touching, B also turned about the contact normal
                turn = Rotation.from_rotvec(unit[i] * rng.uniform(0, np.pi)).as_matrix()
                Rb[i] = Ra[i] @ turn
        elif k == 5:  # disjoint: separated by more than the bounding spheres
            direction = rng.normal(size=3)
            cb[i] = ca[i] + direction / np.linalg.norm(direction) * (np.linalg.norm(da[i]) + np.linalg.norm(db[i]))
        elif k == 6:  # overlapping, 100 m to 1 km from the origin
            far = rng.normal(size=3)
            far = far / np.linalg.norm(far) * rng.uniform(100, 1000)
            ca[i] += far
            cb[i] += far
    return box_corners(ca, da, Ra), box_corners(cb, db, Rb), kinds


def _check_against_reference(n: int, seed: int) -> None:
    a, b, kinds = random_pairs(np.random.default_rng(seed), n)
    ref = np.array([ref_iou_giou(x, y) for x, y in zip(a, b)])
    np.testing.assert_allclose(iou_3d(a, b), ref[:, 0], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(giou_3d(a, b), ref[:, 1], rtol=1e-6, atol=1e-9)
    # The set really covers every kind: overlapping, nested, touching (0) and disjoint pairs.
    assert (ref[kinds == 0, 0] > 0).mean() > 0.5
    assert np.all(ref[kinds == 1, 0] > 0)
    assert np.all(ref[kinds == 3, 0] == 0) and np.all(ref[kinds == 5, 0] == 0)
    assert (ref[kinds == 6, 0] > 0).mean() > 0.5


def test_iou_giou_match_reference_on_1000_pairs() -> None:
    _check_against_reference(1050, seed=0)


def test_pairwise_matches_elementwise() -> None:
    a, b, _ = random_pairs(np.random.default_rng(2), 30)
    np.testing.assert_array_equal(pairwise_iou_3d(a[:12], b).shape, (12, 30))
    np.testing.assert_allclose(pairwise_iou_3d(a[:12], b), iou_3d(a[:12, None], b[None]), rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------------------------
# Exact values and degenerate input.

BOX = box_corners(np.array([0.0, 0.0, 5.0]), np.array([1.0, 2.0, 3.0]), np.eye(3))


def test_iou_exact_values() -> None:
    assert iou_3d(BOX, BOX) == pytest.approx(1.0, abs=1e-12)
    shifted = BOX + np.array([0.5, 0.0, 0.0])  # along l = 3: overlap 2.5 / 3.0 of each
    assert iou_3d(BOX, shifted) == pytest.approx(2.5 / 3.5, rel=1e-9)
    half = box_corners(np.array([0.0, 0.0, 5.0]), np.array([0.5, 2.0, 3.0]), np.eye(3))
    assert iou_3d(BOX, half) == pytest.approx(0.5, rel=1e-9)
    assert giou_3d(BOX, BOX) == pytest.approx(1.0, abs=1e-12)
    apart = BOX + np.array([6.0, 0.0, 0.0])  # gap 3 m along x: hull 9 x 2 x 1
    assert giou_3d(BOX, apart) == pytest.approx(0.0 - (18.0 - 12.0) / 18.0, rel=1e-9)


def test_rotated_identical_far_boxes() -> None:
    R = Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix()
    box = box_corners(np.array([400.0, -250.0, 900.0]), np.array([0.4, 1.7, 0.9]), R)
    assert iou_3d(box, box) == pytest.approx(1.0, abs=1e-9)
    assert iou_3d(box.astype(np.float32), box) == pytest.approx(1.0, abs=1e-3)  # float32 corners still a box


def test_nearly_coincident_boxes_are_continuous() -> None:
    """Tiny rotations of a box about its centre (the threshold region of coplanar faces) give IoU close to 1."""
    rng = np.random.default_rng(5)
    R = Rotation.random(random_state=rng).as_matrix()
    box = box_corners(np.array([1.0, 2.0, 5.0]), np.array([1.0, 2.0, 3.0]), R)
    for angle in 10.0 ** np.arange(-14, -5, 0.5):
        for _ in range(5):
            turn = Rotation.from_rotvec(rng.normal(size=3) * angle).as_matrix()
            centre = np.array([1.0, 2.0, 5.0]) + rng.normal(size=3) * angle
            other = box_corners(centre, np.array([1.0, 2.0, 3.0]), turn @ R)
            assert iou_3d(box, other) == pytest.approx(1.0, abs=1e3 * angle + 1e-12)
            assert iou_3d(other, box) == pytest.approx(1.0, abs=1e3 * angle + 1e-12)


def test_invalid_boxes_give_zero_and_never_raise() -> None:
    sheared = BOX.copy()
    sheared[[4, 5, 6, 7], 0] += 0.3  # a parallelepiped, not a box
    flat = box_corners(np.array([0.0, 0.0, 5.0]), np.array([0.0, 2.0, 3.0]), np.eye(3))
    nan = BOX.copy()
    nan[3, 1] = np.nan
    permuted = BOX[[0, 1, 3, 2, 4, 5, 6, 7]]  # not the Omni3D order
    skewed = BOX.copy()
    skewed[6] += 0.01  # one corner moved: not a box
    bad = np.stack([sheared, flat, nan, permuted, skewed, np.zeros((8, 3))])
    np.testing.assert_array_equal(iou_3d(bad, BOX), 0.0)
    np.testing.assert_array_equal(iou_3d(BOX, bad), 0.0)
    np.testing.assert_array_equal(giou_3d(bad, BOX), -1.0)
    np.testing.assert_array_equal(pairwise_iou_3d(bad, BOX[None]), 0.0)


def test_bad_shapes_raise_input_error() -> None:
    with pytest.raises(InputError):
        iou_3d(np.zeros((4, 3)), BOX)
    with pytest.raises(InputError):
        pairwise_iou_3d(BOX, BOX)


# ---------------------------------------------------------------------------------------------------------------
# Invariances (hypothesis).

floats = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def box_pairs(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    seed = draw(st.integers(0, 2**32 - 1))
    a, b, _ = random_pairs(np.random.default_rng(seed), 7)
    return a, b


@settings(max_examples=40, deadline=None)
@given(box_pairs(), st.lists(floats, min_size=4, max_size=4), st.lists(st.floats(-500, 500), min_size=3, max_size=3))
def test_iou_invariant_under_shared_rigid_motion(pair, quat, shift) -> None:
    a, b = pair
    q = np.asarray(quat) + np.array([1e-3, 0, 0, 0])
    R = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()

    def move(x: np.ndarray) -> np.ndarray:
        return x @ R.T + np.asarray(shift)

    np.testing.assert_allclose(iou_3d(move(a), move(b)), iou_3d(a, b), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(giou_3d(move(a), move(b)), giou_3d(a, b), rtol=1e-7, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(box_pairs())
def test_iou_symmetric(pair) -> None:
    a, b = pair
    np.testing.assert_allclose(iou_3d(a, b), iou_3d(b, a), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(giou_3d(a, b), giou_3d(b, a), rtol=1e-9, atol=1e-12)


# ---------------------------------------------------------------------------------------------------------------
# NHD and Chamfer.


def test_nhd_check_value_is_the_mean() -> None:
    """A [1,2,3] box shifted 0.1 m along x has NHD 0.1 / sqrt(14) = 0.02673 (every corner moves 0.1 m)."""
    value = nhd(BOX + np.array([0.1, 0.0, 0.0]), BOX)
    assert value == pytest.approx(0.1 / np.sqrt(14.0), rel=1e-12)
    assert round(float(value), 5) == 0.02673


@settings(max_examples=30, deadline=None)
@given(box_pairs(), st.floats(0.01, 100.0), st.lists(st.floats(-50, 50), min_size=3, max_size=3))
def test_nhd_scale_invariant(pair, k, pivot) -> None:
    a, b = pair
    p = np.asarray(pivot)
    np.testing.assert_allclose(nhd(k * (a - p) + p, k * (b - p) + p), nhd(a, b), rtol=1e-9)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_nhd_zero_for_symmetric_turn(axis: int) -> None:
    R = Rotation.from_euler("zyx", [0.4, 1.0, -0.2]).as_matrix()
    centre, dims = np.array([1.0, -0.5, 6.0]), np.array([0.6, 1.1, 2.3])
    turn = Rotation.from_rotvec(np.pi * np.eye(3)[axis]).as_matrix()  # 180 deg about a local axis
    gt, turned = box_corners(centre, dims, R), box_corners(centre, dims, R @ turn)
    assert np.abs(turned - gt).max() > 0.5  # the corner order really changed
    assert nhd(turned, gt) == pytest.approx(0.0, abs=1e-12)
    assert iou_3d(turned, gt) == pytest.approx(1.0, abs=1e-12)


def test_nhd_zero_for_permuted_corners() -> None:
    rng = np.random.default_rng(3)
    for _ in range(5):
        assert nhd(BOX[rng.permutation(8)], BOX) == pytest.approx(0.0, abs=1e-12)
        assert nhd(BOX, BOX[rng.permutation(8)]) == pytest.approx(0.0, abs=1e-12)


def test_nhd_broadcasts_and_flags_bad_input() -> None:
    shifts = np.array([0.0, 0.1, 0.2])[:, None, None] * np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(nhd(BOX + shifts, BOX), [0.0, 0.1 / np.sqrt(14), 0.2 / np.sqrt(14)], rtol=1e-12)
    nan = BOX.copy()
    nan[0, 0] = np.nan
    assert np.isnan(nhd(nan, BOX)) and np.isnan(nhd(BOX, np.zeros((8, 3))))


def test_chamfer_l1_matches_definition() -> None:
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(5, 8, 3)), rng.normal(size=(5, 8, 3))
    expected = [
        sum(min(np.abs(p - q).sum() for q in y) for p in x) + sum(min(np.abs(q - p).sum() for p in x) for q in y)
        for x, y in zip(a, b)
    ]
    np.testing.assert_allclose(chamfer_l1(a, b), expected, rtol=1e-12)
    # A small shift (d, d, 0): every corner's nearest is its twin at L1 distance 2 d, both ways: 16 * 2 d.
    assert chamfer_l1(BOX + np.array([0.05, 0.05, 0.0]), BOX) == pytest.approx(1.6, rel=1e-12)
    assert chamfer_l1(BOX[::-1], BOX) == pytest.approx(0.0)

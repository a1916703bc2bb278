"""Projected and exact 2D boxes: the chosen 3D box is moved so that its corners project onto a projected box, and
grown where its projection falls short of an exact tight box."""

import numpy as np
import pytest
from catfree3d.errors import InputError
from catfree3d.runtime.box_fit import fit_to_2d_boxes
from catfree3d.runtime.geometry import box_corners, box_to_2d

K = np.array([[700.0, 0.0, 600.0], [0.0, 700.0, 180.0], [0.0, 0.0, 1.0]])
SIZE = (1200, 360)


def _yaw(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])


def _projected(center: np.ndarray, dims: np.ndarray, R: np.ndarray) -> np.ndarray:
    return box_to_2d(box_corners(center, dims, R), K, np.array(SIZE, dtype=np.float64))[1]  # clipped to the image


def _truth() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    center = np.array([[2.0, 0.8, 12.0], [-4.0, 0.9, 20.0], [0.5, 0.6, 10.0]])  # all inside the image
    dims = np.array([[1.8, 1.5, 4.2], [0.6, 1.7, 0.8], [2.0, 1.7, 4.6]])  # [w, h, l]
    R = np.stack([_yaw(30.0), _yaw(-70.0), _yaw(95.0)])
    return center, dims, R


def test_a_box_that_already_meets_its_projection_stays() -> None:
    center, dims, R = _truth()
    c, d = fit_to_2d_boxes(center, dims, R, _projected(center, dims, R), K, SIZE)
    np.testing.assert_allclose(c, center, atol=1e-6)
    np.testing.assert_allclose(d, dims, rtol=1e-6)


def test_a_box_too_small_and_off_centre_is_moved_onto_its_projection() -> None:
    center, dims, R = _truth()
    boxes = _projected(center, dims, R)
    wh = np.stack([boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1], np.zeros(3)], axis=1) / K[0, 0]
    guess_c = center + np.array([0.25, -0.1, 0.0]) * wh * center[:, 2:3]  # a quarter box width off, a tenth up
    c, d = fit_to_2d_boxes(guess_c, 0.75 * dims, R, boxes, K, SIZE)
    np.testing.assert_allclose(c[:, 2], center[:, 2])  # the depth is the user's: never moved
    np.testing.assert_allclose(d, dims, rtol=0.03)  # the prior pulls a little towards the guess
    np.testing.assert_allclose(_projected(c, d, R), boxes, atol=2.0)
    np.testing.assert_allclose((d / dims)[:, 0], (d / dims)[:, 2], rtol=1e-9)  # the footprint keeps its w / l


def test_a_box_too_low_gets_its_height_back_and_keeps_its_footprint() -> None:
    # the network's failure on real cars: the right footprint, a height 15% low
    center, dims, R = _truth()
    boxes = _projected(center, dims, R)
    c, d = fit_to_2d_boxes(center, dims * [1.0, 0.85, 1.0], R, boxes, K, SIZE)
    np.testing.assert_allclose(d, dims, rtol=0.02)
    np.testing.assert_allclose(_projected(c, d, R), boxes, atol=1.5)


def test_sides_cut_by_the_image_border_are_not_fitted() -> None:
    # a car half out of the right edge: its clipped right side says nothing, the others still fit
    center, dims, R = np.array([[5.5, 0.8, 8.0]]), np.array([[1.8, 1.5, 4.2]]), _yaw(20.0)[None]
    boxes = _projected(center, dims, R)
    assert boxes[0, 2] == pytest.approx(SIZE[0] - 0.5)
    c, d = fit_to_2d_boxes(center, 0.8 * dims, R, boxes, K, SIZE)
    fitted = box_to_2d(box_corners(c, d, R), K, np.array(SIZE, dtype=np.float64))[0]  # unclipped
    np.testing.assert_allclose(fitted[0, [0, 1, 3]], boxes[0, [0, 1, 3]], atol=2.0)
    assert fitted[0, 2] > SIZE[0]  # it still runs past the border, as the true box does


def test_the_fit_commutes_with_the_metric_scale() -> None:
    center, dims, R = _truth()
    boxes = _projected(center, dims, R)
    c, d = fit_to_2d_boxes(center, 0.8 * dims, R, boxes, K, SIZE)
    for k in (0.2, 5.0):
        ck, dk = fit_to_2d_boxes(k * center, 0.8 * k * dims, R, boxes, K, SIZE)
        np.testing.assert_allclose(ck, k * c, rtol=1e-6)
        np.testing.assert_allclose(dk, k * d, rtol=1e-6)


def test_an_exact_box_grows_a_box_that_falls_short_and_leaves_one_that_covers_it() -> None:
    # the network's failure on real photos: a box too low for the silhouette's 2D box
    center, dims, R = _truth()
    boxes = _projected(center, dims, R)
    exact = np.ones(3, dtype=bool)
    c, d = fit_to_2d_boxes(center, dims * [1.0, 0.8, 1.0], R, boxes, K, SIZE, exact)
    proj = _projected(c, d, R)
    np.testing.assert_allclose(d[:, 1], dims[:, 1], rtol=0.03)  # the height comes back
    assert np.all(proj[:, :2] <= boxes[:, :2] + 1.5) and np.all(proj[:, 2:] >= boxes[:, 2:] - 1.5)  # covers it
    # a box whose projection already covers the 2D box (the silhouette lies inside it) is left as it is
    c, d = fit_to_2d_boxes(center, 1.2 * dims, R, boxes, K, SIZE, exact)
    np.testing.assert_allclose(c, center, atol=1e-9)
    np.testing.assert_allclose(d, 1.2 * dims, rtol=1e-9)
    # the same too large box told projected shrinks back onto the box: an equality, not a bound
    c, d = fit_to_2d_boxes(center, 1.2 * dims, R, boxes, K, SIZE)
    np.testing.assert_allclose(d, dims, rtol=0.03)


@pytest.fixture(scope="module")
def detector(tmp_path_factory: pytest.TempPathFactory):
    from catfree3d import Detector3D
    from conftest import build_tiny_bundle

    return Detector3D(build_tiny_bundle(tmp_path_factory)[0])


def test_predict_fits_only_the_boxes_said_to_be_projected(detector) -> None:
    image = np.random.default_rng(0).integers(0, 256, (SIZE[1], SIZE[0], 3), dtype=np.uint8)
    center, dims, R = _truth()
    boxes, z = _projected(center, dims, R), center[:, 2]
    from catfree3d import Detector3D

    refined = detector.predict(image, boxes, z, K, seed=1)
    mixed = detector.predict(image, boxes, z, K, seed=1, box_kind=["projected", "tight", "projected"])
    assert [b.box_kind for b in mixed] == ["projected", "tight", "projected"]
    assert mixed[0].to_dict()["box_kind"] == "projected"
    np.testing.assert_array_equal(mixed[1].bbox3D_cam, refined[1].bbox3D_cam)  # the other boxes' kinds do not matter
    tight = Detector3D(detector.bundle, refine=False).predict(image, boxes, z, K, seed=1)  # as the network saw them
    for i in (0, 2):
        assert np.abs(mixed[i].bbox2D_proj - boxes[i]).max() < np.abs(tight[i].bbox2D_proj - boxes[i]).max()
        assert mixed[i].center_cam[2] == pytest.approx(z[i])
        assert mixed[i].confidence == tight[i].confidence  # the fit moves the box, not the model's certainty
    exact = detector.predict(image, boxes, z, K, seed=1, box_kind="exact")
    for e, t in zip(exact, tight):  # never smaller than the tight box's, and covering its 2D box where it fell short
        assert e.box_kind == "exact" and e.confidence == t.confidence
        assert np.all(e.dimensions >= t.dimensions * (1 - 1e-9))
        assert e.center_cam[2] == pytest.approx(t.center_cam[2])
    with pytest.raises(InputError, match="box_kind"):
        detector.predict(image, boxes, z, K, box_kind="amodal")

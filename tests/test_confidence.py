"""The confidence: exp(-mu) fused with the proposals' spread and the 2D box's height (catfree3d.runtime.confidence)
and its export-time fit."""

from __future__ import annotations

import numpy as np
import pytest

from catfree3d.models_spec import ConfidenceSpec, parse_confidence
from catfree3d.runtime.confidence import confidences, log_relative_spread

CAL = ConfidenceSpec(mu_weight=0.7, spread_weight=0.3, bias=2.3, log_spread_range=(-6.0, -2.0),
                     log_spread_default=-4.5, fit_objects=1000, box_height_weight=0.2,
                     log_box_height_range=(np.log(4.0), np.log(400.0)))
#: A fit without the box term, as the first format-4 bundles wrote it.
CAL_NO_BOX = ConfidenceSpec(mu_weight=0.7, spread_weight=0.3, bias=2.3, log_spread_range=(-6.0, -2.0),
                            log_spread_default=-4.5, fit_objects=1000)


def _objects(rng: np.random.Generator, n: int = 6, p: int = 5):
    mu = rng.uniform(2.0, 6.0, (n, p))
    dims = rng.uniform(0.3, 5.0, (n, 3))
    spread = np.linalg.norm(dims, axis=1) * np.exp(rng.uniform(-5.5, -2.5, n))
    top = rng.uniform(0.0, 100.0, n)
    boxes = np.stack([top, top, top + rng.uniform(5.0, 50.0, n), top + rng.uniform(5.0, 300.0, n)], axis=1)
    return mu, spread, dims, boxes


def test_without_a_fit_the_confidence_is_exp_minus_mu():
    mu, spread, dims, boxes = _objects(np.random.default_rng(0))
    assert np.array_equal(confidences(None, mu, spread, dims, boxes), np.exp(-mu))


def test_fitted_confidence_follows_the_formula_and_keeps_the_min_mu_proposal_first():
    mu, spread, dims, boxes = _objects(np.random.default_rng(1))
    conf = confidences(CAL, mu, spread, dims, boxes)
    s = np.log(spread / np.linalg.norm(dims, axis=1))
    b = np.log(boxes[:, 3] - boxes[:, 1])
    np.testing.assert_allclose(conf, np.exp(-(0.7 * mu + 0.3 * s[:, None] + 0.2 * b[:, None] + 2.3)))
    assert np.array_equal(conf.argmax(axis=1), mu.argmin(axis=1))
    # a wider spread (the proposals disagree) or a taller box lowers the confidence of every proposal of that object
    wider, taller = spread.copy(), boxes.copy()
    wider[0] *= 3
    taller[0, 3] += 40.0
    for got in (confidences(CAL, mu, wider, dims, boxes), confidences(CAL, mu, spread, dims, taller)):
        assert np.all(got[0] < conf[0]) and np.array_equal(got[1:], conf[1:])
    # a fit without the box term does not look at the boxes
    np.testing.assert_allclose(confidences(CAL_NO_BOX, mu, spread, dims, taller),
                               np.exp(-(0.7 * mu + 0.3 * s[:, None] + 2.3)))


def test_fitted_confidence_is_free_of_metres():
    mu, spread, dims, boxes = _objects(np.random.default_rng(2))
    for k in (0.2, 5.0):
        np.testing.assert_allclose(confidences(CAL, mu, k * spread, k * dims, boxes),
                                   confidences(CAL, mu, spread, dims, boxes))


def test_spread_and_box_outside_the_fit_are_clipped_and_a_single_proposal_takes_the_median():
    dims = np.array([[1.0, 2.0, 2.0]])  # diagonal 3 m
    mu = np.array([[4.0, 5.0]])
    box = np.array([[10.0, 10.0, 30.0, 50.0]])  # 40 px tall
    b = 0.2 * np.log(40.0)
    zero = confidences(CAL, mu, np.array([0.0]), dims, box)  # identical proposals: s = -inf, clipped to -6
    np.testing.assert_allclose(zero, np.exp(-(0.7 * mu + 0.3 * -6.0 + b + 2.3)))
    huge = confidences(CAL, mu, np.array([30.0]), dims, box)
    np.testing.assert_allclose(huge, np.exp(-(0.7 * mu + 0.3 * -2.0 + b + 2.3)))
    single = confidences(CAL, mu[:, :1], np.array([0.0]), dims, box)
    np.testing.assert_allclose(single, np.exp(-(0.7 * 4.0 + 0.3 * -4.5 + b + 2.3)))
    # a box smaller (or larger) than any the fit saw is as confident as the fit's smallest (largest), no more
    for height, bound in ((0.5, 4.0), (2.0, 4.0), (900.0, 400.0)):
        tiny_or_huge = np.array([[10.0, 10.0, 30.0, 10.0 + height]])
        np.testing.assert_allclose(confidences(CAL, mu, np.array([0.0]), dims, tiny_or_huge),
                                   np.exp(-(0.7 * mu + 0.3 * -6.0 + 0.2 * np.log(bound) + 2.3)))
    assert np.isneginf(log_relative_spread(np.array([0.0]), dims))[0]


def test_the_fit_recovers_known_weights_and_refuses_what_it_cannot_fit():
    from catfree3d.export.confidence_fit import fit
    from catfree3d.runtime.errors import InputError

    rng = np.random.default_rng(3)
    mu = rng.uniform(2.0, 6.0, 4000)
    s = rng.uniform(-6.0, -2.0, 4000)
    b = rng.uniform(1.0, 6.0, 4000)
    err = 0.05 * np.exp(0.8 * mu + 0.4 * s + 0.2 * b + 1.5 + rng.normal(0.0, 0.3, 4000))
    got = fit(mu, s, b, err)
    assert got["mu_weight"] == pytest.approx(0.8, abs=0.02) and got["spread_weight"] == pytest.approx(0.4, abs=0.02)
    assert got["box_height_weight"] == pytest.approx(0.2, abs=0.02)
    assert got["bias"] == pytest.approx(1.5, abs=0.1) and got["residual_std"] == pytest.approx(0.3, abs=0.02)
    low, high = got["log_spread_range"]
    assert got["fit_objects"] == 4000 and low < got["log_spread_default"] < high
    assert 1.0 <= got["log_box_height_range"][0] < got["log_box_height_range"][1] <= 6.0
    assert parse_confidence(got).box_height_weight == got["box_height_weight"]  # a valid spec section
    # without boxes: the first format-4 form, read with the box adding nothing
    plain = fit(mu, s, None, 0.05 * np.exp(0.8 * mu + 0.4 * s + 1.5 + rng.normal(0.0, 0.3, 4000)))
    assert "box_height_weight" not in plain and plain["spread_weight"] == pytest.approx(0.4, abs=0.02)
    assert parse_confidence(plain).log_box_height_range is None
    # a spread or box that says nothing (or the wrong thing) gets weight 0, not a negative one
    anti = 0.05 * np.exp(0.8 * mu - 0.4 * s - 0.3 * b + rng.normal(0.0, 0.3, 4000))
    refit = fit(mu, s, b, anti)
    assert refit["spread_weight"] == 0.0 and refit["box_height_weight"] == 0.0
    assert refit["mu_weight"] == pytest.approx(0.8, abs=0.05)
    with pytest.raises(InputError, match="mu does not predict the error"):
        fit(-mu, s, b, err)
    with pytest.raises(InputError, match="usable objects, at least 50 needed"):
        fit(mu[:10], s[:10], b[:10], err[:10])


def test_the_shipped_bundle_has_a_fitted_confidence():
    from catfree3d.runtime.bundle import default_bundle_path, read_spec

    spec = read_spec(default_bundle_path())
    assert spec.format_version == 5 and spec.uint8_backbone and spec.confidence is not None
    assert spec.confidence.fit_objects >= 500 and spec.confidence.spread_weight > 0
    assert spec.confidence.box_height_weight > 0 and spec.confidence.log_box_height_range is not None

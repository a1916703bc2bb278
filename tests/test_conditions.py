"""Night and haze looks of a daylight image (catfree3d.conditions): what each does to the pixels, errors."""

import json

import numpy as np
import pytest
from catfree3d.conditions import (
    EVAL_CONDITIONS,
    Condition,
    apply_condition,
    draw_condition,
    parse_condition,
)
from catfree3d.errors import InputError


def _scene() -> tuple[np.ndarray, np.ndarray]:
    """A 40 x 60 grey-to-white ramp image and its depth map: 2 m on the left, 300 m on the right, sky (NaN) on top."""
    ramp = np.tile(np.linspace(80, 255, 60), (40, 1))
    rgb = np.repeat(ramp[..., None], 3, axis=2).astype(np.uint8)
    depth = np.tile(np.linspace(2.0, 300.0, 60), (40, 1))
    depth[:10] = np.nan
    return rgb, depth


def test_night_darkens_adds_noise_and_darkens_the_sky_more() -> None:
    rgb, depth = _scene()
    dark = EVAL_CONDITIONS["night"]
    out = apply_condition(rgb, dark, np.random.default_rng(0), depth)
    assert out.shape == rgb.shape and out.dtype == np.uint8
    assert out.mean() < 0.8 * rgb.mean()
    quiet = apply_condition(rgb, Condition("night", gain=dark.gain, sky=dark.sky, cast=dark.cast, boost=dark.boost),
                            np.random.default_rng(0), depth)
    assert np.abs(out.astype(float) - quiet).std() > 1.0  # the low-light sensor noise
    np.testing.assert_array_equal(out, apply_condition(rgb, dark, np.random.default_rng(0), depth))
    no_sky = apply_condition(rgb, dark, np.random.default_rng(0))
    assert out[:10].mean() < no_sky[:10].mean() and np.array_equal(out[10:], no_sky[10:])


def test_haze_fades_with_depth_to_the_airlight() -> None:
    rgb, depth = _scene()
    haze = Condition("haze", visibility=100.0, airlight=0.5)
    out = apply_condition(rgb, haze, np.random.default_rng(0), depth).astype(float)
    grey = 255 * 0.5 ** (1 / 2.2)
    assert np.allclose(out[:10], grey, atol=1)  # the sky: all airlight
    lin, lin_out = (rgb[20, :, 0] / 255.0) ** 2.2, (out[20, :, 0] / 255.0) ** 2.2
    transmission = (lin_out - 0.5) / (lin - 0.5)  # Koschmieder: I = J t + A (1 - t)
    far = np.abs(lin - 0.5) > 0.2  # columns whose scene is far enough from the airlight to read t off
    np.testing.assert_allclose(transmission[far], np.exp(-3 * depth[20, far] / 100.0), atol=0.03)
    with pytest.raises(InputError, match="haze.* needs the image's depth map"):
        apply_condition(rgb, haze, np.random.default_rng(0))
    with pytest.raises(InputError, match="depth map shape"):
        apply_condition(rgb, haze, np.random.default_rng(0), depth[:, :-1])


def test_training_draws_span_both_and_only_night_without_depth() -> None:
    draws = [draw_condition(np.random.default_rng(k), True) for k in range(200)]
    assert 60 < sum(d.name == "haze" for d in draws) < 140
    assert all(40.0 <= d.visibility <= 600.0 for d in draws if d.name == "haze")
    assert all(0.045 <= d.gain <= 0.35 and d.boost >= 1.0 for d in draws if d.name == "night")
    assert {draw_condition(np.random.default_rng(k), False).name for k in range(50)} == {"night"}


def test_eval_severities_by_name_and_a_record_that_rebuilds_them() -> None:
    for name in ("night", "haze"):
        c = parse_condition(name)
        record = c.record()
        assert record["name"] == name and Condition.from_record(json.loads(json.dumps(record))) == c
    assert "150 m visibility" in parse_condition("haze").describe()
    with pytest.raises(InputError, match="--image-condition must be one of night, haze, got 'rain'"):
        parse_condition("rain")

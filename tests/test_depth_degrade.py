"""Depth maps degraded as a real depth source's (catfree3d.depth_degrade): what training and ``eval
--depth-map-degrade`` rely on."""

from __future__ import annotations

import numpy as np
import pytest
from catfree3d.depth_degrade import (
    LIDAR_ELEVATION_DEG,
    MAX_BLUR_PX,
    MAX_NOISE,
    MapDegradation,
    degrade_depth_map,
    lidar_pixels,
    training_degradation,
)
from catfree3d.errors import InputError


def _post_before_wall() -> np.ndarray:
    """A (60, 80) map: a wall at 8 m, a post at 2 m in columns 38..41, no depth in the top-left 10 x 10 corner."""
    depth = np.full((60, 80), 8.0)
    depth[:, 38:42] = 2.0
    depth[:10, :10] = np.nan
    return depth


def test_no_degradation_keeps_the_map_and_noise_has_its_size() -> None:
    depth = _post_before_wall()
    kept = degrade_depth_map(depth, MapDegradation(0.0, 0.0), np.random.default_rng(0))
    np.testing.assert_array_equal(kept, depth)
    noisy = degrade_depth_map(depth, MapDegradation(0.0, 0.02), np.random.default_rng(0))
    ratio = np.log(noisy / depth)[np.isfinite(depth)]
    assert abs(ratio.std() - 0.02) < 0.002 and abs(ratio.mean()) < 0.002
    np.testing.assert_array_equal(np.isnan(noisy), np.isnan(depth))


def test_blur_mixes_depths_across_edges_but_not_into_missing_depth() -> None:
    """The smear pulls the post's edge pixels towards the wall (the flying pixels of a real sensor), leaves the
    wall far from the post at 8 m (missing depth does not pull towards 0) and keeps the missing corner missing."""
    depth = _post_before_wall()
    out = degrade_depth_map(depth, MapDegradation(1.5, 0.0), np.random.default_rng(0))
    assert 2.0 < out[30, 38] < 8.0 and 2.0 < out[30, 37] < 8.0
    np.testing.assert_allclose(out[30, 10:30], 8.0, atol=1e-9)
    np.testing.assert_allclose(out[11:14, 5], 8.0, atol=1e-9)
    assert np.isnan(out[2:8, 2:8]).all()


def test_training_draws_are_fixed_per_image_and_within_their_bounds() -> None:
    drawn = [training_degradation(i, 0.7) for i in range(400)]
    kept = sum(d is None for d in drawn)
    assert 80 < kept < 160  # about 30% of maps stay exact
    for d in drawn:
        if d is not None:
            assert 0 <= d[0].blur_px <= MAX_BLUR_PX and 0 <= d[0].noise <= MAX_NOISE
    again = training_degradation(3, 0.7)
    assert (again is None) == (drawn[3] is None) and (again is None or again[0] == drawn[3][0])
    assert all(training_degradation(i, 0.0) is None for i in range(50))


def test_a_sparse_map_keeps_that_fraction_of_its_valid_pixels_unchanged() -> None:
    """``keep``: a LiDAR's projected returns, a few per cent of the pixels, each with its exact (or noised) depth;
    the dense draws before it are those of the same smear and noise without it."""
    depth = _post_before_wall()
    sparse = degrade_depth_map(depth, MapDegradation(0.0, 0.0, 0.05), np.random.default_rng(0))
    kept = np.isfinite(sparse)
    assert 0.03 < kept.sum() / np.isfinite(depth).sum() < 0.07
    np.testing.assert_array_equal(sparse[kept], depth[kept])
    dense = degrade_depth_map(depth, MapDegradation(0.0, 0.02), np.random.default_rng(1))
    noisy = degrade_depth_map(depth, MapDegradation(0.0, 0.02, 0.05), np.random.default_rng(1))
    np.testing.assert_array_equal(noisy[np.isfinite(noisy)], dense[np.isfinite(noisy)])
    assert "5% of the pixels kept" in MapDegradation(0.0, 0.0, 0.05).describe()
    assert "kept" not in MapDegradation(1.5, 0.02).describe()


def test_a_lidar_map_keeps_the_pixels_its_level_beams_hit() -> None:
    """``beams``: a level scanner's rows of returns. Down the centre column of a level camera each beam is one row,
    at the row of its elevation, none above the top beam; a camera pitched down 10 degrees sees the same beams 10
    degrees higher in its image; only hit pixels keep their depth, which needs the map's K."""
    K = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
    level = lidar_pixels((320, 240), K, 16)
    low, high = LIDAR_ELEVATION_DEG
    rows = np.flatnonzero(level[:, 160])
    elevations = np.linspace(low, high, 16)
    expected = np.rint(120 - 300 * np.tan(np.radians(elevations)))
    np.testing.assert_array_equal(rows, np.sort(expected[(expected >= 0) & (expected < 240)]).astype(int))
    pitch = np.radians(10.0)
    pitched = lidar_pixels((320, 240), K, 16, (0.0, np.cos(pitch), np.sin(pitch)))
    top = np.flatnonzero(pitched[:, 160])[0]
    assert top == int(np.rint(120 - 300 * np.tan(np.radians(high + 10.0))))
    depth = _post_before_wall()
    K_map = np.array([[60.0, 0.0, 40.0], [0.0, 60.0, 30.0], [0.0, 0.0, 1.0]])
    scanned = degrade_depth_map(depth, MapDegradation(0.0, 0.0, beams=32), np.random.default_rng(0), K_map)
    hit = lidar_pixels((80, 60), K_map, 32) & np.isfinite(depth)
    np.testing.assert_array_equal(np.isfinite(scanned), hit)
    np.testing.assert_array_equal(scanned[hit], depth[hit])
    with pytest.raises(ValueError, match="needs the map's intrinsics"):
        degrade_depth_map(depth, MapDegradation(0.0, 0.0, beams=32), np.random.default_rng(0))
    assert MapDegradation.parse("0,0,lidar64") == MapDegradation(0.0, 0.0, beams=64)
    assert "64-beam LiDAR" in MapDegradation(0.0, 0.0, beams=64).describe()


@pytest.mark.parametrize("text", ["1.5", "a,b", "1,2,3,4", "-1,0.02", "1,nan", "0,0,0", "0,0,1.5", "0,0,lidar0",
                                  "0,0,lidarx", "0,0,lidar300"])
def test_a_bad_degradation_is_a_one_line_error(text: str) -> None:
    with pytest.raises(InputError, match="--depth-map-degrade|degradation"):
        MapDegradation.parse(text)
    assert MapDegradation.parse("1.5,0.02") == MapDegradation(1.5, 0.02)
    assert MapDegradation.parse("0,0.01,0.05") == MapDegradation(0.0, 0.01, 0.05)

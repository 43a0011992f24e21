"""Terrain generators: deterministic per key, each checked for its defining property."""

import math

import jax
import numpy as np
import pytest

from segwalk_mjx.terrain import generators as terrain
from segwalk_mjx.terrain.grid import DEFAULT_GRID as GRID


def centre_row(h):
    return np.asarray(h)[GRID.nrow // 2]


@pytest.mark.parametrize("name", terrain.TERRAIN_NAMES)
def test_deterministic_per_key_and_in_hfield_range(name):
    code = terrain.TERRAIN_CODES[name]
    a = terrain.terrain_heights(jax.random.key(7), code)
    b = terrain.terrain_heights(jax.random.key(7), code)
    assert a.shape == (GRID.nrow, GRID.ncol)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    data = np.asarray(terrain.to_hfield_data(a))
    assert data.shape == (GRID.nrow * GRID.ncol,) and data.min() >= 0 and data.max() <= 1
    # data * z_max reproduces the heights (no clipping of any shipped terrain)
    np.testing.assert_allclose(data.reshape(GRID.nrow, GRID.ncol) * GRID.z_max, np.asarray(a), atol=1e-6)


@pytest.mark.parametrize("name", ["rough", "hill", "stairs"])
def test_different_keys_give_different_terrain(name):
    code = terrain.TERRAIN_CODES[name]
    a = terrain.terrain_heights(jax.random.key(1), code)
    b = terrain.terrain_heights(jax.random.key(2), code)
    assert np.abs(np.asarray(a) - np.asarray(b)).max() > 1e-3


def test_hill_is_smooth_climbs_and_descends_within_13_3_degrees():
    h = centre_row(terrain.hill(jax.random.key(3)))
    slope = np.diff(h) / GRID.cell
    slope_deg = np.degrees(np.arctan(slope))
    assert slope_deg.max() == pytest.approx(13.3, abs=0.3)
    assert slope_deg.min() == pytest.approx(-13.3, abs=0.3)
    # No kinks: the slope changes by at most one cell's share of its linear ramp, also at the feet.
    ramp = math.tan(math.radians(13.3)) / (terrain.HILL_LENGTH / 4) * GRID.cell
    assert np.abs(np.diff(slope)).max() <= 1.01 * ramp
    # Quadratic pieces: the second difference is piecewise constant (+ramp, -ramp, -ramp, +ramp).
    curvature = np.diff(slope) / ramp
    assert np.isin(np.round(curvature[np.abs(curvature) > 0.5]), [-1.0, 1.0]).all()
    # It climbs to its top and comes down again, within the grid and before ``feature_end``.
    top = int(np.argmax(h))
    assert h[top] == pytest.approx(terrain.hill_peak(), abs=1e-3) and h[0] == 0 and h[-1] == 0
    xs = GRID.xs()
    assert xs[np.flatnonzero(h > 1e-6)].max() <= terrain.feature_end("hill")
    assert (h >= 0).all() and np.asarray(terrain.hill(jax.random.key(3))).std(axis=0).max() < 1e-6  # uniform in y


def test_stairs_are_ten_up_ten_down_of_0_2_by_0_04():
    h = centre_row(terrain.stairs(jax.random.key(5)))
    jumps = np.diff(h)
    risers = jumps[np.abs(jumps) > 1e-4]
    assert len(risers) == 20
    np.testing.assert_allclose(risers[:10], 0.04, atol=1e-6)
    np.testing.assert_allclose(risers[10:], -0.04, atol=1e-6)
    edges = np.flatnonzero(np.abs(jumps) > 1e-4)
    treads = np.diff(edges) * GRID.cell
    np.testing.assert_allclose(treads[:9], 0.2, atol=GRID.cell + 1e-9)  # 0.2 m treads to one cell
    assert h.max() == pytest.approx(0.4, abs=1e-6)


def test_rough_statistics_and_correlation_length():
    z = terrain.PAPER_LITERAL_ROUGH_Z_SCALE
    fields = [np.asarray(terrain.rough(jax.random.key(s), z_scale=z)) for s in range(4)]
    for f in fields:
        assert f.min() == pytest.approx(0.0, abs=1e-6) and f.max() == pytest.approx(z, abs=1e-5)
    # Squared-exponential covariance: autocorrelation at lag l is exp(-1/2) = 0.61.
    lag = int(round(terrain.ROUGH_CORR_LENGTH / GRID.cell))
    acs = []
    for f in fields:
        z = f - f.mean()
        acs.append((z[:, :-lag] * z[:, lag:]).mean() / z.var())
    assert np.mean(acs) == pytest.approx(math.exp(-0.5), abs=0.06)
    # heights have a spread of a few centimetres (peak-to-peak 0.3 m over ~700 correlation cells)
    assert 0.02 < np.mean([f.std() for f in fields]) < 0.08
    # the default scale is a third of it
    default = np.asarray(terrain.rough(jax.random.key(0)))
    assert default.max() == pytest.approx(terrain.ROUGH_Z_SCALE, abs=1e-5)


@pytest.mark.parametrize("corr_length", [0.1, 0.4])
def test_rough_correlation_length_is_a_traced_per_trial_value(corr_length):
    """One compiled generator serves any correlation length; the field's autocorrelation follows it."""
    gen = jax.jit(lambda k, ell: terrain.terrain_heights(k, terrain.ROUGH, GRID, 0.1, ell))
    fields = [np.asarray(gen(jax.random.key(s), corr_length)) for s in range(3)]
    gen(jax.random.key(0), 0.77)  # another value: same compiled function
    assert gen._cache_size() == 1
    lag = int(round(corr_length / GRID.cell))
    acs = []
    for f in fields:
        z = f - f.mean()
        acs.append((z[:, :-lag] * z[:, lag:]).mean() / z.var())
    assert np.mean(acs) == pytest.approx(math.exp(-0.5), abs=0.08)


def test_height_lookup_matches_grid():
    h = terrain.stairs(jax.random.key(5))
    xs, ys = GRID.xs(), GRID.ys()
    for c, r in [(10, 20), (100, 60), (200, 5)]:
        assert float(terrain.height_at(h, xs[c], ys[r])) == pytest.approx(float(h[r, c]), abs=1e-6)


def test_hill_slope_and_stair_riser_are_per_trial_terrain_parameters():
    """The difficulty knobs: traced per trial (one compiled generator), each shaping its own trial,
    and the paper's values give the paper's terrain bit for bit."""
    gen = jax.jit(jax.vmap(lambda k, c, s, r: terrain.terrain_heights(k, c, GRID, hill_slope_deg=s, stair_riser=r)))
    keys = jax.vmap(jax.random.key)(np.array([3, 3, 5, 5]))
    codes = np.array([terrain.HILL, terrain.HILL, terrain.STAIRS, terrain.STAIRS])
    slopes = np.array([13.3, 25.0, 13.3, 13.3], np.float32)
    risers = np.array([0.04, 0.04, 0.04, 0.025], np.float32)
    h = np.asarray(gen(keys, codes, slopes, risers))[:, GRID.nrow // 2]
    # Compiled like the rollout compiles them (eager and jitted differ in the last bit anyway).
    paper = jax.jit(jax.vmap(lambda k, c: terrain.terrain_heights(k, c, GRID)))(keys, codes)
    np.testing.assert_array_equal(h[[0, 2]], np.asarray(paper)[[0, 2], GRID.nrow // 2])
    steep = np.degrees(np.arctan(np.diff(h[1]) / GRID.cell))
    assert steep.max() == pytest.approx(25.0, abs=0.6) and steep.min() == pytest.approx(-25.0, abs=0.6)
    assert h[1].max() == pytest.approx(terrain.hill_peak(25.0), abs=2e-3)
    jumps = np.diff(h[3])
    np.testing.assert_allclose(jumps[np.abs(jumps) > 1e-4][:10], 0.025, atol=1e-6)
    assert h[3].max() == pytest.approx(0.25, abs=1e-6)
    # Their largest values still fit the heightfield's elevation range.
    assert terrain.hill_peak(35.0) < GRID.z_max and 10 * 0.05 <= GRID.z_max + 1e-12


def test_body_height_is_the_segments_clearance_over_the_stairs_top():
    """A long robot standing on the stairs' top at its nominal height is not low: the ground of
    the body height is the mean under the segments, not the ground under their centroid."""
    from segwalk_mjx.metrics.body_frame import posture
    from segwalk_mjx.metrics.locomotion import fell
    from segwalk_mjx.model.dims import SEGMENT_SPACING

    h = terrain.stairs(jax.random.key(5))
    row = centre_row(h)
    top = GRID.xs()[row >= row.max() - 1e-6]  # the top's grid columns
    n, clearance = 8, 0.1  # segments, m above each one's own ground
    x = 0.5 * (top[0] + top[-1]) + SEGMENT_SPACING * (np.arange(n)[::-1] - (n - 1) / 2)  # head first
    ground = np.asarray(terrain.height_at(h, x, np.zeros(n)))
    assert np.ptp(ground) >= 3 * terrain.STAIR_RISER - 1e-6  # the body spans several steps
    seg_pos = np.stack([x, np.zeros(n), ground + clearance], axis=-1)
    seg_zaxis = np.tile([0.0, 0.0, 1.0], (n, 1))

    mean_ground = float(terrain.mean_height_under(h, seg_pos[:, 0], seg_pos[:, 1]))
    assert mean_ground == pytest.approx(ground.mean(), abs=1e-6)
    pose = posture(seg_pos, seg_zaxis, mean_ground)
    assert float(pose["height"]) == pytest.approx(clearance, abs=1e-6)
    # The centroid's own ground would read it more than half its height low, i.e. fallen.
    centroid_ground = float(terrain.height_at(h, x.mean(), 0.0))
    assert float(posture(seg_pos, seg_zaxis, centroid_ground)["height"]) < 0.5 * clearance

    time = np.arange(50) * 0.04  # 2 s standing there
    series = np.full(50, float(pose["height"]))
    zeros = np.zeros(50)
    assert not fell(series, zeros, zeros, time, nominal_height=clearance)

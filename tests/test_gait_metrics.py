"""Tests of the gait statistics on constructed phasors and synthetic observation arrays."""

from __future__ import annotations

import numpy as np
import pytest

from segwalk_mjx.metrics import gait
from segwalk_mjx.metrics.gait import (
    SUMMARY_KEYS,
    contraction_rate,
    even_odd_phase_difference,
    fell,
    fit_phaser_from_obs,
    foot_slip,
    gait_period,
    lock_time_periods,
    phase_error,
    segment_signals,
    steady_state_error,
    summarize_batch,
    summarize_trial,
)

RATE_HZ = 100.0
DURATION_S = 20.0
FREQUENCY_HZ = 1.0
LAG_TAU_S = 1.5  # time constant of the neighbour lag's decay to pi
SPEED_MPS = 0.1
HEIGHT_M = 0.12
SPACING_M = 0.2


# ----------------------------------------------------------------------------------------------
# Phase differences.


def test_exact_antiphase_has_zero_error():
    time = np.linspace(0.0, 5.0, 501)
    base = 2.0 * np.pi * time
    for num_segments in (2, 3, 4, 8):
        phases = np.stack([base + np.pi * k for k in range(num_segments)])
        diff = even_odd_phase_difference(phases)
        np.testing.assert_allclose(np.abs(diff), np.pi, atol=1e-9)
        np.testing.assert_allclose(phase_error(diff), 0.0, atol=1e-9)


def test_known_offsets():
    time = np.linspace(0.0, 3.0, 301)
    base = 1.7 * time
    for offset in (-2.5, -1.0, 0.0, 0.4, 2.0, 3.0):
        # Even segments at base, odd ones at base - offset: arg(even / odd) = offset.
        phases = np.stack([base, base - offset, base + 2 * np.pi, base - offset + 4 * np.pi])
        diff = even_odd_phase_difference(phases)
        np.testing.assert_allclose(diff, offset, atol=1e-9)
        expected_error = abs(np.angle(np.exp(1j * (offset - np.pi))))
        np.testing.assert_allclose(phase_error(diff), expected_error, atol=1e-9)
    # Output range is (-pi, pi] and the error range [0, pi].
    diff = even_odd_phase_difference(np.stack([np.zeros(3), np.full(3, np.pi)]))
    np.testing.assert_allclose(diff, -np.pi + 2 * np.pi, atol=1e-12)
    assert np.all(phase_error(np.linspace(-10, 10, 101)) <= np.pi)


def test_leading_axes_and_bad_n():
    rng = np.random.default_rng(0)
    phases = rng.uniform(-5, 5, size=(2, 3, 4, 50))
    diff = even_odd_phase_difference(phases)
    assert diff.shape == (2, 3, 50)
    np.testing.assert_allclose(diff[1, 2], even_odd_phase_difference(phases[1, 2]))
    with pytest.raises(ValueError):
        even_odd_phase_difference(np.zeros((1, 10)))


def test_gait_period():
    time = np.arange(0.0, 10.0, 0.01)
    np.testing.assert_allclose(gait_period(2.0 * np.pi * time / 0.8 + 0.3, time), 0.8)
    assert np.isnan(gait_period(np.zeros_like(time), time))


# ----------------------------------------------------------------------------------------------
# Lock time, steady state, contraction.


def test_lock_time_of_exponential_decay():
    period = 0.5
    time = np.arange(0.0, 12.0, 0.005)
    tau_periods = 1.2
    error = 2.5 * np.exp(-time / period / tau_periods)
    expected = tau_periods * np.log(2.5 / 0.3)  # periods
    lock = lock_time_periods(error, time, period, threshold=0.3, hold_periods=3)
    assert lock == pytest.approx(expected, abs=0.02)
    # Per-period decay factor exp(-1 / tau).
    assert contraction_rate(error, time, period) == pytest.approx(np.exp(-1 / tau_periods), rel=1e-6)
    # Too short a hold after the crossing: not locked.
    short = time < (expected + 2.0) * period
    assert np.isnan(lock_time_periods(error[short], time[short], period, hold_periods=3))
    assert lock_time_periods(error[short], time[short], period, hold_periods=1) == pytest.approx(expected, abs=0.02)
    # A late excursion longer than a tenth of a period moves the lock after it; a shorter one does not.
    late = np.searchsorted(time, 4.0)
    blip, bumped = error.copy(), error.copy()
    blip[late : late + 9] = 1.0  # 0.09 periods
    bumped[late : late + 11] = 1.0  # 0.11 periods
    assert lock_time_periods(blip, time, period) == pytest.approx(expected, abs=0.02)
    assert lock_time_periods(bumped, time, period) == pytest.approx((time[late + 11]) / period, abs=1e-9)
    assert lock_time_periods(bumped, time, period, max_fraction_above=0.25) == pytest.approx(expected, abs=0.02)
    # Never below: NaN; locked from the start: 0 and contraction not estimable.
    assert np.isnan(lock_time_periods(np.full_like(time, 1.0), time, period))
    assert lock_time_periods(np.full_like(time, 0.1), time, period) == 0.0
    assert np.isnan(contraction_rate(np.full_like(time, 0.1), time, period))
    # Vectorised over leading axes.
    both = np.stack([error, bumped])
    np.testing.assert_allclose(
        lock_time_periods(both, time, np.array([period, period])),
        [lock_time_periods(error, time, period), lock_time_periods(bumped, time, period)],
    )


def test_contraction_starts_at_peak():
    period = 1.0
    time = np.arange(0.0, 10.0, 0.01)
    # The error first rises for 0.3 periods, then decays by a factor 0.4 per period.
    decay = 2.0 * 0.4 ** (time - 0.3)
    error = np.where(time < 0.3, 0.5 + 1.5 * time / 0.3, decay)
    assert contraction_rate(error, time, period) == pytest.approx(0.4, rel=1e-6)
    # A pre-lock window too short after the peak is not estimable.
    assert np.isnan(contraction_rate(np.where(time < 0.1, 1.0, 0.05), time, period))


def test_steady_state_error_window():
    time = np.arange(0.0, 10.0, 0.01)
    error = np.where(time >= 6.5, 0.1 + 0.02 * np.sin(2 * np.pi * 5.0 * time), 1.0)  # whole cycles
    mean, std = steady_state_error(error, time, period=1.0, last_periods=3)
    assert mean == pytest.approx(0.1, abs=2e-3)
    assert std == pytest.approx(0.02 / np.sqrt(2), rel=0.05)


def test_fall_criteria():
    time = np.arange(0.0, 4.0, 0.01)
    zeros = np.zeros_like(time)
    height = np.full_like(time, 0.12)
    assert not fell(height, zeros, zeros, time, nominal_height=0.12)
    dip = height.copy()
    dip[(time > 1.0) & (time < 1.3)] = 0.02  # 0.3 s low: not a fall
    assert not fell(dip, zeros, zeros, time, nominal_height=0.12)
    dip[(time > 2.0) & (time < 2.7)] = 0.02  # 0.7 s low: fall
    assert fell(dip, zeros, zeros, time, nominal_height=0.12)
    tilt = zeros.copy()
    tilt[200] = np.deg2rad(61)
    assert fell(height, zeros, tilt, time, nominal_height=0.12)
    assert fell(height, -tilt, zeros, time, nominal_height=0.12)
    assert not fell(np.full_like(time, np.nan), zeros, zeros, time, nominal_height=0.12)


def test_foot_slip():
    time = np.arange(0.0, 1.0, 0.01)
    foot_pos = np.zeros((time.size, 2, 2, 3))
    contact = np.ones((time.size, 2, 2), dtype=bool)
    assert foot_slip(foot_pos, contact, time) == pytest.approx(0.0)
    foot_pos[:, 0, 1, 0] = 0.05 * time  # one foot slides at 0.05 m/s, three are planted
    assert foot_slip(foot_pos, contact, time) == pytest.approx(0.05 / 4)
    contact[:, 1] = False
    contact[:, 0, 0] = False  # only the sliding foot is in contact
    foot_pos[:, 0, 1, 2] = 3.0 * time  # vertical motion is not slip
    assert foot_slip(foot_pos, contact, time) == pytest.approx(0.05)
    assert np.isnan(foot_slip(foot_pos, np.zeros_like(contact), time))


# ----------------------------------------------------------------------------------------------
# Synthetic trials: N segments whose phases are phi_n = 2 pi f t + phi_0 + n lag(t), with the
# neighbour lag decaying exponentially to pi. For N = 4 the even/odd error is exactly
# |lag(t) - pi| = |lag0 - pi| exp(-t / tau).


def synthetic_obs(rng, initial_lags, num_segments=4, noise=1e-3, bob=0.003):
    """Batched observation dict of trials with the given initial neighbour lags (rad).

    ``noise`` (m or rad) is added to the measured channels, ``bob`` (m) is the vertical
    oscillation amplitude of each segment.
    """
    time = np.arange(0.0, DURATION_S, 1.0 / RATE_HZ)
    lags = np.pi + (np.asarray(initial_lags)[:, None] - np.pi) * np.exp(-time / LAG_TAU_S)
    start = rng.uniform(0.0, 2.0 * np.pi, size=(len(initial_lags), 1, 1))
    segment = np.arange(num_segments)[None, None, :]
    phase = 2.0 * np.pi * FREQUENCY_HZ * time[None, :, None] + start + segment * lags[:, :, None]
    batch, samples = phase.shape[:2]

    seg_pos = np.zeros((batch, samples, num_segments, 3))
    seg_pos[..., 0] = SPEED_MPS * time[None, :, None] - SPACING_M * segment  # head first
    seg_pos[..., 2] = HEIGHT_M + bob * np.sin(phase)
    seg_zaxis = np.zeros_like(seg_pos)
    seg_zaxis[..., 2] = 1.0

    leg_phase = np.stack([phase, phase + np.pi], axis=-1)  # (B, T, N, 2): legs alternate
    foot_rel = np.zeros((batch, samples, num_segments, 2, 3))
    foot_rel[..., 0] = 0.06 * np.cos(leg_phase)
    foot_rel[..., 1] = np.array([0.1, -0.1])
    lift = np.maximum(np.sin(leg_phase), 0.0) ** 2  # swing in half the cycle, stance in the other
    foot_rel[..., 2] = -HEIGHT_M + 0.04 * lift
    foot_pos = seg_pos[..., None, :] + foot_rel
    obs = {
        "time": time,
        "seg_pos": seg_pos,
        "seg_zaxis": seg_zaxis,
        "foot_pos": foot_pos + noise * rng.normal(size=foot_pos.shape),
        "yaw": 0.5 * np.sin(phase) + noise * rng.normal(size=phase.shape),
        "roll": -0.5 + 0.35 * np.tanh(3.0 * np.sin(leg_phase)) + noise * rng.normal(size=leg_phase.shape),
        "contact": lift < 1e-3,
        "ground_z": np.zeros((batch, samples)),
        "diverged": np.zeros((batch, samples), dtype=bool),
    }
    return obs


def single(obs, index):
    """One trial of a batched observation dict."""
    return {key: (value if key == "time" else value[index]) for key, value in obs.items()}


@pytest.fixture(scope="module")
def trained_phaser():
    rng = np.random.default_rng(2024)
    training = synthetic_obs(rng, [np.pi, np.pi + 0.2])
    return fit_phaser_from_obs([training, single(synthetic_obs(rng, [np.pi]), 0)], transient_s=1.0)


def test_segment_signals_shape_and_frame_invariance():
    rng = np.random.default_rng(1)
    obs = single(synthetic_obs(rng, [np.pi], noise=0.0, bob=0.0), 0)
    signals = segment_signals(obs)
    assert signals.shape == (4, 7, int(DURATION_S * RATE_HZ))
    # Left foot x = 0.06 cos(phi) along the body, yaw = 0.5 sin(phi).
    np.testing.assert_allclose((signals[:, 0] / 0.06) ** 2 + (signals[:, 4] / 0.5) ** 2, 1.0, atol=1e-9)
    # Rotating and translating the whole world leaves the signals unchanged.
    angle = 0.8
    rotation = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    moved = dict(obs)
    moved["seg_pos"] = obs["seg_pos"] @ rotation.T + np.array([3.0, -1.0, 0.5])
    moved["seg_zaxis"] = obs["seg_zaxis"] @ rotation.T
    moved["foot_pos"] = obs["foot_pos"] @ rotation.T + np.array([3.0, -1.0, 0.5])
    np.testing.assert_allclose(segment_signals(moved), signals, atol=1e-12)
    # Channel meanings: foot x along the body, foot z below the segment.
    assert np.all(signals[:, 1] < 0) and np.all(signals[:, 3] < 0)
    np.testing.assert_allclose(signals[:, 4], obs["yaw"].T)
    np.testing.assert_allclose(signals[:, 5], obs["roll"][..., 0].T)


def test_summarize_batch_synthetic(trained_phaser):
    rng = np.random.default_rng(99)
    initial_lags = np.array([0.3, 1.2, 2.0, 4.0])
    obs = synthetic_obs(rng, initial_lags)
    summary = summarize_batch(
        obs, trained_phaser, nominal_height=HEIGHT_M, body_length=0.8, transient_s=5.0, phase_backend="numpy"
    )
    assert set(summary) == set(SUMMARY_KEYS)
    assert all(value.shape == (4,) for value in summary.values())
    expected_lock = LAG_TAU_S * np.log(np.abs(initial_lags - np.pi) / 0.3) * FREQUENCY_HZ
    print("lock time periods", summary["lock_time_periods"], "expected", expected_lock)
    print("contraction", summary["contraction_rate"], "expected", np.exp(-1 / (LAG_TAU_S * FREQUENCY_HZ)))
    print("steady error", summary["steady_error_mean_rad"], summary["steady_error_std_rad"])
    np.testing.assert_allclose(summary["period_s"], 1.0 / FREQUENCY_HZ, rtol=0.01)
    np.testing.assert_allclose(summary["lock_time_periods"], expected_lock, atol=0.3)
    np.testing.assert_allclose(summary["contraction_rate"], np.exp(-1 / (LAG_TAU_S * FREQUENCY_HZ)), atol=0.1)
    assert np.all(summary["steady_error_mean_rad"] < 0.05)
    assert np.all(summary["steady_error_std_rad"] < 0.05)
    np.testing.assert_allclose(np.abs(summary["steady_phase_difference_rad"]), np.pi, atol=0.05)
    assert np.all(summary["neighbour_plv"] > 0.95)
    np.testing.assert_allclose(summary["speed_mps"], SPEED_MPS, rtol=0.02)
    np.testing.assert_allclose(summary["speed_body_lengths_per_period"], SPEED_MPS / 0.8, rtol=0.03)
    np.testing.assert_allclose(summary["heading_drift_rad"], 0.0, atol=1e-6)
    np.testing.assert_allclose(summary["height_mean_m"], HEIGHT_M, atol=1e-3)
    np.testing.assert_allclose(summary["pitch_mean_rad"], 0.0, atol=0.01)
    np.testing.assert_allclose(summary["roll_maxabs_rad"], 0.0, atol=1e-9)
    np.testing.assert_allclose(summary["contact_fraction"], 0.5, atol=0.05)
    assert np.all(np.isfinite(summary["foot_slip_mps"]))
    assert not summary["fell"].any() and not summary["diverged"].any()
    # Chunked processing gives the same records.
    chunked = summarize_batch(
        obs,
        trained_phaser,
        nominal_height=HEIGHT_M,
        body_length=0.8,
        transient_s=5.0,
        chunk_trials=3,
        phase_backend="numpy",
    )
    for key in SUMMARY_KEYS:
        np.testing.assert_allclose(chunked[key], summary[key], rtol=1e-6, atol=1e-6)
    # Chunks summarised in threads: the same records bit for bit as one after the other.
    chunk_options = dict(nominal_height=HEIGHT_M, body_length=0.8, transient_s=5.0, chunk_trials=1)
    serial = summarize_batch(obs, trained_phaser, phase_backend="numpy", threads=1, **chunk_options)
    threaded = summarize_batch(obs, trained_phaser, phase_backend="numpy", threads=4, **chunk_options)
    for key in SUMMARY_KEYS:
        np.testing.assert_array_equal(threaded[key], serial[key], err_msg=key)
    # The single-trial summary is the same record.
    record = summarize_trial(
        single(obs, 2), trained_phaser, nominal_height=HEIGHT_M, body_length=0.8, transient_s=5.0, phase_backend="numpy"
    )
    for key in SUMMARY_KEYS:
        np.testing.assert_allclose(record[key], summary[key][2], rtol=1e-6, atol=1e-6)
    assert isinstance(record["fell"], bool) and isinstance(record["speed_mps"], float)


def test_diverged_trial_gives_nans(trained_phaser):
    rng = np.random.default_rng(5)
    obs = synthetic_obs(rng, [0.5, 2.0, 1.0])
    options = {"nominal_height": HEIGHT_M, "body_length": 0.8, "transient_s": 5.0, "phase_backend": "numpy"}
    reference = summarize_batch(obs, trained_phaser, **options)
    # Trial 1 diverges at step 800: NaN state from there (a frozen copy would do as well).
    step = 800
    obs["diverged"][1, step:] = True
    for key in ("seg_pos", "foot_pos", "yaw", "roll"):
        obs[key][1, step:] = np.nan
    summary = summarize_batch(obs, trained_phaser, **options)
    assert summary["diverged"].tolist() == [False, True, False]
    assert summary["fell"][1] == np.False_
    for key in SUMMARY_KEYS:
        if key in ("fell", "diverged"):
            continue
        assert np.isnan(summary[key][1]), key
        np.testing.assert_allclose(summary[key][[0, 2]], reference[key][[0, 2]], rtol=1e-6, atol=1e-9)
    record = summarize_trial(single(obs, 1), trained_phaser, **options)
    assert record["diverged"] is True
    assert all(np.isnan(value) for key, value in record.items() if key not in ("fell", "diverged"))


def test_fit_phaser_skips_diverged_and_requires_data():
    rng = np.random.default_rng(6)
    obs = synthetic_obs(rng, [np.pi, np.pi])
    obs["diverged"][:] = True
    with pytest.raises(ValueError):
        fit_phaser_from_obs([obs])
    assert gait.diverged(obs).tolist() == [True, True]


def test_simulator_style_flags(trained_phaser):
    # The simulator returns a per-trial final flag ``diverged`` (B,) next to ``diverged_series``
    # (B, T), a time axis starting one sample after t = 0 and extra integer state codes.
    rng = np.random.default_rng(8)
    obs = synthetic_obs(rng, [0.5, 2.0])
    obs["time"] = obs["time"] + 1.0 / RATE_HZ
    obs["diverged_series"] = obs.pop("diverged")
    obs["diverged_series"][0, 1500:] = True
    obs["diverged"] = obs["diverged_series"].any(axis=-1)
    obs["yaw_code"] = np.zeros(obs["yaw"].shape, dtype=np.int8)
    summary = summarize_batch(obs, trained_phaser, nominal_height=HEIGHT_M, body_length=0.8, transient_s=5.0)
    assert summary["diverged"].tolist() == [True, False]
    assert np.isnan(summary["speed_mps"][0]) and np.isfinite(summary["speed_mps"][1])
    del obs["diverged_series"]  # the per-trial flag alone is enough
    assert gait.diverged(obs).tolist() == [True, False]
    record = summarize_trial(single(obs, 1), trained_phaser, nominal_height=HEIGHT_M, body_length=0.8, transient_s=5.0)
    assert record["diverged"] is False and np.isfinite(record["lock_time_periods"])


def test_slopes_of_a_row_do_not_depend_on_the_rows_beside_it():
    """heading_drift and gait_period: a trial's number is the same, bit for bit, alone and in a
    batch (a matrix product's BLAS blocking depends on the batch size; walk-off trials are
    summarised alone, the rest together)."""
    from segwalk_mjx.metrics.locking import gait_period
    from segwalk_mjx.metrics.locomotion import heading_drift

    rng = np.random.default_rng(7)
    time = np.linspace(0.04, 70.0, 1750)
    values = np.cumsum(rng.normal(0.01, 0.3, size=(37, 1750)), axis=-1)
    for function in (heading_drift, gait_period):
        together = function(values, time)
        alone = np.array([function(values[i : i + 1], time)[0] for i in range(len(values))])
        np.testing.assert_array_equal(together, alone)

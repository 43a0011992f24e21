"""The lock statistic on trials whose lock instant is known: synthetic phases seen through robot-like signals.

Each segment's true phase is ``w t + (i mod 2) (pi + e(t))`` plus a small random walk, so the true
even/odd error is ``e(t)`` up to that jitter; the signals are the 7 channels of
``segment_signals`` drawn as functions of the phase (yaw: plateaus and swings; rolls: one lift per
cycle each; feet follow), plus noise. Three estimators go through the same criterion: the truth,
our Phaser (trained on the trials, as the sweeps do), and the crude Hilbert phase of the yaw
angle alone. Our Phaser must give the truth's answer everywhere; the crude phase must not.
"""

import numpy as np
import pytest

from segwalk_mjx.metrics import Phaser, even_odd_phase_difference, hilbert_yaw_phases, lock_time_periods, phase_error

RATE_HZ = 25.0  # the sweeps' observation rate
PERIOD_S = 1.8  # about the 3-segment robot's gait period
DURATION_S = 16.0
THRESHOLD = 0.3  # rad, the default lock threshold
TIME = np.arange(int(DURATION_S * RATE_HZ)) / RATE_HZ
LOCK_TOL_PERIODS = 0.4  # ours against the truth (measured: at most 0.3, in slow convergence)
SEEDS = (1, 2, 3)

SCENARIOS = {  # true even/odd error e(t), rad
    "started locked": lambda t: 0.0 * t,
    "held at 0.2 rad": lambda t: 0.2 + 0.0 * t,  # inside the threshold: locked from the start
    "held apart, 0.45 rad": lambda t: 0.45 + 0.0 * t,  # outside: never locked
    "converging, tau 1.5 s": lambda t: 1.2 * np.exp(-t / 1.5),
    "converging, tau 3 s": lambda t: 1.2 * np.exp(-t / 3.0),
}


def _ramp(c, start, width):
    """Periodic 0 -> 1 -> 0 trapezoid in cycle fraction c: up over [start, start + width], down half a cycle later."""
    up = np.clip(((c - start) % 1.0) / width, 0.0, 1.0)
    down = np.clip(((c - start - 0.5) % 1.0) / width, 0.0, 1.0)
    return np.where(((c - start) % 1.0) < 0.5, up, 1.0 - down)


def robot_like_signals(phase, rng, noise=0.02):
    """(7, T) channels of one segment from its phase (rad), in ``SIGNAL_CHANNELS`` order."""
    c = (phase / (2 * np.pi)) % 1.0
    yaw = -0.6 + 1.2 * _ramp(c, 0.15, 0.15)  # holds at +-0.6 rad, swings in 15% of a cycle
    lift_left = np.exp(-(((((c - 0.2) + 0.5) % 1.0 - 0.5) / 0.07) ** 2))  # lifted during the swing
    lift_right = np.exp(-(((((c - 0.7) + 0.5) % 1.0 - 0.5) / 0.07) ** 2))
    x = np.stack(
        [
            0.12 * np.sin(yaw),
            -0.15 + 0.12 * lift_left,
            -0.12 * np.sin(yaw),
            -0.15 + 0.12 * lift_right,
            yaw,
            -0.9 + 0.8 * lift_left,
            -0.9 + 0.8 * lift_right,
        ]
    )
    return x + noise * x.std(axis=1, keepdims=True) * rng.standard_normal(x.shape)


def trial(error_fn, seed, n_segments=3, jitter=0.02):
    """(N, 7, T) signals and (N, T) true phases with even/odd error ``error_fn(TIME)``."""
    rng = np.random.default_rng(seed)
    w = 2 * np.pi / PERIOD_S
    e = error_fn(TIME)
    start = rng.uniform(0, 2 * np.pi)
    phases = []
    for i in range(n_segments):
        walk = np.zeros_like(TIME)  # AR(1) phase jitter, std `jitter`, correlation time 0.4 s
        for k in range(1, len(TIME)):
            walk[k] = 0.9 * walk[k - 1] + jitter * np.sqrt(1 - 0.81) * rng.standard_normal()
        phases.append(w * TIME + (i % 2) * (np.pi + e) + walk + start)
    phases = np.array(phases)
    return np.stack([robot_like_signals(p, rng) for p in phases]), phases


def lock(phases):
    return float(lock_time_periods(phase_error(even_odd_phase_difference(phases)), TIME, PERIOD_S, THRESHOLD))


@pytest.fixture(scope="module")
def trials():
    return {(name, seed): trial(fn, seed) for name, fn in SCENARIOS.items() for seed in SEEDS}


@pytest.fixture(scope="module")
def phaser(trials):
    # one estimator for all trials of a case, as the sweeps train it
    return Phaser.fit([seg for signals, _ in trials.values() for seg in signals])


def _same(a, b, tol):
    return (np.isnan(a) and np.isnan(b)) or abs(a - b) <= tol


def test_our_phaser_finds_the_known_lock_instant_and_a_crude_phase_does_not(trials, phaser):
    ours_wrong, crude_wrong, rows = [], [], []
    for (name, seed), (signals, truth) in trials.items():
        t_true = lock(truth)
        t_ours = lock(phaser.phase_batch(signals, backend="numpy"))
        t_crude = lock(hilbert_yaw_phases(signals[:, 4].T))
        rows.append(f"{name} seed {seed}: truth {t_true:.2f} ours {t_ours:.2f} crude {t_crude:.2f}")
        if not _same(t_ours, t_true, LOCK_TOL_PERIODS):
            ours_wrong.append(rows[-1])
        if not _same(t_crude, t_true, LOCK_TOL_PERIODS):
            crude_wrong.append(rows[-1])
    print("\n".join(rows))
    # the truth itself: locked from the start, never, or after the decay crossed the threshold
    assert lock(trials[("started locked", 1)][1]) == pytest.approx(0.0, abs=0.05)
    assert np.isnan(lock(trials[("held apart, 0.45 rad", 1)][1]))
    assert not ours_wrong, ours_wrong
    # the crude phase misses the offset lock in every seed: its yaw-only phase ripples past the threshold
    assert sum(r.startswith("held at 0.2 rad") for r in crude_wrong) == len(SEEDS), crude_wrong


def test_a_brief_stumble_does_not_undo_a_lock(trials, phaser):
    # 0.1 s at 0.6 rad, 6 periods in: under a tenth of a period, so the truth stays locked from 0
    stumble = lambda t: 0.6 * ((t > 6 * PERIOD_S) & (t < 6 * PERIOD_S + 0.1))  # noqa: E731
    signals, truth = trial(stumble, seed=4)
    assert lock(truth) == pytest.approx(0.0, abs=0.05)
    assert lock(phaser.phase_batch(signals, backend="numpy")) == pytest.approx(0.0, abs=0.05)


def _settling(seed, segment=1, tau_s=1.0):
    """Locked phases, but one segment's roll and foot-height channels settle from an offset (as a
    stance posture does after the drop): a change of waveform, not of phase."""
    signals, truth = trial(SCENARIOS["started locked"], seed)
    decay = np.exp(-TIME / tau_s)
    for channel, offset in ((1, 0.05), (3, 0.05), (5, 0.3), (6, 0.3)):  # foot z (m), roll (rad)
        signals[segment, channel] += offset * decay
    return signals, truth


def _ripple(phases, cycle):
    error = phase_error(even_odd_phase_difference(phases))
    return np.ptp(error[(TIME >= cycle * PERIOD_S) & (TIME < (cycle + 1) * PERIOD_S)])


@pytest.mark.parametrize("seed", SEEDS)
def test_a_settling_posture_is_not_read_as_a_phase_error(trials, phaser, seed):
    signals, truth = _settling(seed)
    assert lock(truth) == 0.0
    ours = phaser.phase_batch(signals, backend="numpy")
    assert lock(ours) == pytest.approx(0.0, abs=0.05)
    assert max(_ripple(ours, c) for c in (1, 2, 3)) < 0.15
    # The cause, shown: without the local detrend the Hilbert transform's long tails carry the
    # settling into later cycles as a within-cycle ripple that delays the lock.
    plain = Phaser.fit([seg for s, _ in trials.values() for seg in s], detrend=False)
    leaked = plain.phase_batch(signals, backend="numpy")
    assert _ripple(leaked, 2) > 0.2 and lock(leaked) > 1.0


def test_the_worst_pair_sees_a_tail_out_of_step_that_the_even_odd_sums_hide():
    """8 segments in anti-phase except the last two, which lag together by d(t) = 1.5 e^(-t/2 s):
    each class's phasor sum then stays exactly in anti-phase (the two offsets cancel in the
    difference), so the paper's even/odd error is 0 and locks at once, while the pair (5, 6) is
    d(t) off and locks when d(t) falls below the threshold, at 2 ln(1.5 / 0.3) = 3.22 s."""
    from segwalk_mjx.metrics import worst_pair_error

    lag = 1.5 * np.exp(-TIME / 2.0)
    omega = 2 * np.pi / PERIOD_S
    phases = np.array([omega * TIME + np.pi * k + (lag if k >= 6 else 0.0) for k in range(8)])
    even_odd = phase_error(even_odd_phase_difference(phases))
    pair = worst_pair_error(phases)
    np.testing.assert_allclose(even_odd, 0.0, atol=1e-9)
    np.testing.assert_allclose(pair, lag, atol=1e-9)
    start_lock = lock_time_periods(even_odd, TIME, PERIOD_S, THRESHOLD)
    pair_lock = lock_time_periods(pair, TIME, PERIOD_S, THRESHOLD)
    assert start_lock == 0.0
    expected = 2.0 * np.log(1.5 / THRESHOLD) / PERIOD_S
    assert abs(pair_lock - expected) <= 1.0 / (RATE_HZ * PERIOD_S)  # within one sample

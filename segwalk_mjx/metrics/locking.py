"""Per-segment signals, phase differences and phase-locking statistics.

Phase locking follows the paper: each segment's phase comes from a :class:`Phaser` applied to
its 7-D signal (:func:`segment_signals`); the even/odd phase difference is
``arg(sum_even e^{i phi} / sum_odd e^{i phi})`` and its error from the ideal anti-phase is
``|wrap(diff - pi)|``.

Lock (:func:`lock_time_periods`) is judged a period at a time: locked from the first
one-period window after which no one-period window spends more than 10% of its samples at or
above the threshold (0.3 rad). It is tested on trials whose lock instant is known
(``tests/test_lock.py``: synthetic phases seen through robot-like signals): our Phaser finds the
truth's lock within 0.3 periods when started locked, held at 0.2 rad, held apart at 0.45 rad
and converging with time constants of 0.8 and 1.7 periods; the crude phase (Hilbert phase of
the yaw angle alone) never locks the 0.2 rad offset, its phase rippling past the threshold, and
locks a slow convergence 0.3-0.5 periods late. The previous rule (every sample below the
threshold to the end) let one sample decide: a 0.1 s stumble six periods in left even the
truth "never locked". Why a crude phase can still look right on real trials: near exact
anti-phase the yaw waveform's half-wave symmetry gives even and odd segments the same
phase-dependent bias, which cancels in their difference, so estimators only part away from
anti-phase (on 8 flat trials of the quick sweep's initial states both lock 8/8, medians 0.69
and 0.95 periods, one trial apart by 1.4 periods).

Steady error and its estimator sensitivity: ``steady_error_mean_rad`` is the Phaser's;
``steady_error_hilbert_rad`` is the same statistic from the crude phase, a fit-free cross-check
stored beside it. Measured on flat trials (3 segments, medians over trials): 0.014-0.016 rad
with the default Phaser, 0.014-0.016 at Fourier order 4 or 10, 0.009 from the motor angles
alone, 0.020-0.022 from the feet alone, 0.010-0.018 from the crude phase (single trials up to
0.06). So read a flat steady error as "about 0.01-0.02 rad", not as a third digit; rough: 0.022-
0.033 over the same estimators.
"""

from __future__ import annotations

import warnings

import numpy as np

from segwalk_mjx.metrics.body_frame import body_frame
from segwalk_mjx.metrics.defaults import (
    DEFAULT_HOLD_PERIODS,
    DEFAULT_LOCK_MAX_FRACTION,
    DEFAULT_LOCK_THRESHOLD_RAD,
    DEFAULT_STEADY_PERIODS,
)

# Channel order of the per-segment signal (segment_signals).
SIGNAL_CHANNELS = (
    "left_foot_x",
    "left_foot_z",
    "right_foot_x",
    "right_foot_z",
    "yaw",
    "left_roll",
    "right_roll",
)

# Contraction-rate fit: errors below this floor are left out of the log fit (log of ~0 is
# dominated by estimation noise), and at least this much pre-lock data is needed.
CONTRACTION_ERROR_FLOOR_RAD = 1e-3
CONTRACTION_MIN_PERIODS = 0.25
CONTRACTION_MIN_SAMPLES = 5


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to (-pi, pi]."""
    wrapped = np.angle(np.exp(1j * np.asarray(angle, dtype=np.float64)))
    return np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)


# ----------------------------------------------------------------------------------------------
# Signals and phase differences.


def segment_signals(obs: dict, frame: tuple | None = None) -> np.ndarray:
    """The paper's 7-D per-segment signal.

    Foot positions are taken relative to their segment and expressed along the body frame's
    forward (x) and up (z) axes, so walking drift and heading changes do not enter.

    Args:
        obs: observation dict (see :mod:`.gait`); uses ``seg_pos`` (..., T, N, 3),
            ``seg_zaxis`` (..., T, N, 3), ``foot_pos`` (..., T, N, 2, 3) m, ``yaw`` (..., T, N)
            rad and ``roll`` (..., T, N, 2) rad.
        frame: ``body_frame`` of ``obs`` if the caller has it already (it is the costly part).

    Returns:
        (..., N, 7, T) signals, channels in :data:`SIGNAL_CHANNELS` order: left foot x (m),
        left foot z (m), right foot x (m), right foot z (m), yaw (rad), left roll (rad), right
        roll (rad).
    """
    seg_pos = np.asarray(obs["seg_pos"], dtype=np.float64)
    foot_pos = np.asarray(obs["foot_pos"], dtype=np.float64)
    yaw = np.asarray(obs["yaw"], dtype=np.float64)
    roll = np.asarray(obs["roll"], dtype=np.float64)
    if frame is None:
        frame = body_frame(seg_pos, np.asarray(obs["seg_zaxis"], dtype=np.float64))
    _, x_axis, _, z_axis = frame
    relative = foot_pos - seg_pos[..., None, :]  # (..., T, N, 2, 3)
    forward = np.einsum("...tnlk,...tk->...tnl", relative, x_axis)
    up = np.einsum("...tnlk,...tk->...tnl", relative, z_axis)
    channels = np.stack(
        [
            forward[..., 0],
            up[..., 0],
            forward[..., 1],
            up[..., 1],
            yaw,
            roll[..., 0],
            roll[..., 1],
        ],
        axis=-1,
    )  # (..., T, N, 7)
    return np.moveaxis(channels, -3, -1)


def even_odd_phase_difference(phases: np.ndarray) -> np.ndarray:
    """Phase difference between even and odd segments (paper).

    Args:
        phases: (..., N, T) segment phases (rad), segments 0..N-1 (0 counts as even), N >= 2.

    Returns:
        (..., T) ``arg(sum_even e^{i phi} / sum_odd e^{i phi})`` (rad) in (-pi, pi].
    """
    phases = np.asarray(phases, dtype=np.float64)
    if phases.ndim < 2 or phases.shape[-2] < 2:
        raise ValueError("phases must have shape (..., N, T) with N >= 2")
    phasors = np.exp(1j * phases)
    even = phasors[..., 0::2, :].sum(axis=-2)
    odd = phasors[..., 1::2, :].sum(axis=-2)
    return _wrap(np.angle(even * np.conj(odd)))


def phase_error(diff: np.ndarray) -> np.ndarray:
    """Error of an even/odd phase difference from ideal anti-phase.

    Args:
        diff: (...) phase difference (rad).

    Returns:
        (...) ``|wrap(diff - pi)|`` (rad) in [0, pi].
    """
    return np.abs(_wrap(np.asarray(diff, dtype=np.float64) - np.pi))


def worst_pair_error(phases: np.ndarray) -> np.ndarray:
    """Error of the least synchronised neighbour pair from anti-phase, sample by sample.

    The even/odd difference sums each class's phasors first, so on a long robot a few segments
    out of step barely move it (8 segments on CPU: locked by it within a period while tail pairs
    were 0.2-0.7 rad off for 3-5 periods more). This is the strict reading: every neighbour pair
    must be in anti-phase.

    Args:
        phases: (..., N, T) segment phases (rad), N >= 2.

    Returns:
        (..., T) ``max_k |wrap(phi_k - phi_{k+1} - pi)|`` (rad) in [0, pi].
    """
    phases = np.asarray(phases, dtype=np.float64)
    return phase_error(phases[..., :-1, :] - phases[..., 1:, :]).max(axis=-2)


def hilbert_yaw_phases(yaw: np.ndarray) -> np.ndarray:
    """A crude, fit-free phase of each segment: the Hilbert phase of its yaw angle alone.

    The cross-check for the Phaser's steady-state error (:func:`summarize_batch`). The mean is
    removed and the record padded by even reflection (half its length each side) against edge
    effects; nothing else.

    Args:
        yaw: (..., T, N) rad.

    Returns:
        (..., N, T) unwrapped phase (rad).
    """
    y = np.moveaxis(np.asarray(yaw, dtype=np.float64), -2, -1)
    y = np.where(np.isfinite(y), y, 0.0)
    y = y - y.mean(axis=-1, keepdims=True)
    samples = y.shape[-1]
    pad = min(samples // 2, samples - 1)
    padded = np.pad(y, [(0, 0)] * (y.ndim - 1) + [(pad, pad)], mode="reflect")
    n = padded.shape[-1]
    gain = np.zeros(n)  # one-sided spectrum: the analytic signal
    gain[0] = 1.0
    gain[1 : (n + 1) // 2] = 2.0
    if n % 2 == 0:
        gain[n // 2] = 1.0
    analytic = np.fft.ifft(np.fft.fft(padded, axis=-1) * gain, axis=-1)[..., pad : pad + samples]
    return np.unwrap(np.angle(analytic), axis=-1)


def neighbour_plv(phases: np.ndarray) -> np.ndarray:
    """Phase-locking value of neighbouring segments, averaged over the N - 1 pairs.

    Args:
        phases: (..., N, T) segment phases (rad).

    Returns:
        (...) mean over pairs of ``|mean_t exp(i (phi_k - phi_{k+1}))|``, in [0, 1]; 1 is a
        constant lag.
    """
    phases = np.asarray(phases, dtype=np.float64)
    lags = np.exp(1j * (phases[..., :-1, :] - phases[..., 1:, :]))
    return np.abs(lags.mean(axis=-1)).mean(axis=-1)


def gait_period(phase: np.ndarray, time: np.ndarray) -> np.ndarray:
    """Gait period from the mean phase rate.

    The rate is the least-squares slope of the unwrapped phase against time, which is less
    sensitive to the less reliable edge samples than end-minus-start.

    Args:
        phase: (..., T) unwrapped phase (rad).
        time: (T,) s.

    Returns:
        (...) period ``2 pi / rate`` (s); NaN where the phase does not advance.
    """
    phase = np.asarray(phase, dtype=np.float64)
    time = np.asarray(time, dtype=np.float64)
    centred_time = time - time.mean()
    # Row by row, not a batch-dependent matrix product (locomotion.heading_drift).
    rate = np.sum((phase - phase.mean(axis=-1, keepdims=True)) * centred_time, axis=-1) / np.sum(
        centred_time * centred_time
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(rate > 0, 2.0 * np.pi / np.where(rate > 0, rate, 1.0), np.nan)


# ----------------------------------------------------------------------------------------------
# Locking statistics.


def lock_time_periods(
    error: np.ndarray,
    time: np.ndarray,
    period: np.ndarray,
    threshold: float = DEFAULT_LOCK_THRESHOLD_RAD,
    hold_periods: float = DEFAULT_HOLD_PERIODS,
    start_time: float = 0.0,
    max_fraction_above: float = DEFAULT_LOCK_MAX_FRACTION,
) -> np.ndarray:
    """Time to phase lock, in gait periods.

    Judged a period at a time: the record is locked from the start of the first one-period
    window after which every one-period window (to the end of the record) has at most
    ``max_fraction_above`` of its samples at or above ``threshold``; the lock time is the first
    sample below the threshold from there on, and the rest of the record must last at least
    ``hold_periods`` periods. A brief excursion (a stumble, one bad estimate) does not undo a
    lock; an error that stays above the threshold for part of every cycle (a within-cycle
    ripple, or a sustained offset seen through a distorted phase estimate) does. Lock times are
    measured from ``start_time`` (the trial's start, t = 0 for the simulator's time axis, whose
    first sample is one sample interval later).

    Args:
        error: (..., T) phase error (rad); NaN counts as above the threshold.
        time: (T,) s, uniformly sampled.
        period: (...) gait period (s).
        threshold: lock threshold (rad).
        hold_periods: the record must last at least this many periods after the lock.
        start_time: time (s) the lock time is counted from.
        max_fraction_above: share of a one-period window allowed at or above the threshold.

    Returns:
        (...) ``(t_lock - start_time) / period``; NaN if the record never locks (or the period
        is not finite or longer than the record).
    """
    error = np.asarray(error, dtype=np.float64)
    time = np.asarray(time, dtype=np.float64)
    period = np.broadcast_to(np.asarray(period, dtype=np.float64), error.shape[:-1])
    samples = error.shape[-1]
    dt = (time[-1] - time[0]) / max(samples - 1, 1)
    above = ~(error < threshold)  # NaN -> above
    with np.errstate(invalid="ignore"):
        width = np.where(np.isfinite(period) & (period > 0), np.rint(period / dt), 0).astype(np.int64)
    width = np.where((width >= 1) & (width <= samples), width, 0)[..., None]  # (..., 1); 0: no lock
    counts = np.concatenate([np.zeros(above.shape[:-1] + (1,)), np.cumsum(above, axis=-1)], axis=-1)
    start = np.arange(samples)
    end = start + width  # window [start, end)
    full = (end <= samples) & (width > 0)
    in_window = np.take_along_axis(counts, np.minimum(end, samples), axis=-1) - counts[..., :samples]
    good = ~full | (in_window <= max_fraction_above * width)
    # good_from[i]: every full window starting at i or later is good.
    good_from = np.flip(np.logical_and.accumulate(np.flip(good, axis=-1), axis=-1), axis=-1)
    # good_from is True on a suffix and full on a prefix: they meet iff a full window starts the
    # final good run.
    judged = np.any(good_from & full, axis=-1)
    first_window = np.argmax(good_from & full, axis=-1)
    below_after = ~above & (start >= first_window[..., None])
    first_below = np.argmax(below_after, axis=-1)
    lock_time = time[first_below]
    held = (time[-1] - lock_time) >= hold_periods * period
    ok = judged & np.any(below_after, axis=-1) & held
    with np.errstate(invalid="ignore", divide="ignore"):
        periods = (lock_time - start_time) / period
    return np.where(ok & np.isfinite(periods), periods, np.nan)


def _window_mask(time: np.ndarray, period: np.ndarray, last_periods: float) -> np.ndarray:
    """(..., T) mask of the samples within the last ``last_periods`` periods."""
    period = np.asarray(period, dtype=np.float64)[..., None]
    return time >= time[-1] - last_periods * period


def steady_state_error(
    error: np.ndarray, time: np.ndarray, period: np.ndarray, last_periods: float = DEFAULT_STEADY_PERIODS
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of the phase error over the last periods of the record.

    Args:
        error: (..., T) phase error (rad).
        time: (T,) s.
        period: (...) gait period (s); NaN gives NaN.
        last_periods: window length in periods.

    Returns:
        mean (...), std (...) in rad.
    """
    error = np.asarray(error, dtype=np.float64)
    window = np.where(_window_mask(np.asarray(time, dtype=np.float64), period, last_periods), error, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # empty windows -> NaN
        return np.nanmean(window, axis=-1), np.nanstd(window, axis=-1)


def contraction_rate(
    error: np.ndarray,
    time: np.ndarray,
    period: np.ndarray,
    threshold: float = DEFAULT_LOCK_THRESHOLD_RAD,
    hold_periods: float = DEFAULT_HOLD_PERIODS,
    start_time: float = 0.0,
) -> np.ndarray:
    """Per-period decay factor of the phase error before lock.

    Least-squares fit of ``log(error)`` against time in periods over the decay before lock:
    from the largest error before the lock time up to the lock time (:func:`lock_time_periods`;
    to the end of the record if it never locks), leaving out errors below
    :data:`CONTRACTION_ERROR_FLOOR_RAD`. Starting at the peak skips the initial rise that random
    initial phases often show in the first fraction of a period. The result ``exp(slope)`` is the
    factor by which the error shrinks per period: < 1 contracting, about 1 neutral, > 1
    diverging.

    Args:
        error: (..., T) phase error (rad).
        time: (T,) s.
        period: (...) gait period (s).
        threshold: lock threshold (rad), as in :func:`lock_time_periods`.
        hold_periods: hold time (periods), as in :func:`lock_time_periods`.
        start_time: time origin (s), as in :func:`lock_time_periods`.

    Returns:
        (...) decay factor per period; NaN when fewer than
        :data:`CONTRACTION_MIN_SAMPLES` samples or less than :data:`CONTRACTION_MIN_PERIODS`
        periods lie between the peak and the lock (e.g. already locked at the start).
    """
    error = np.asarray(error, dtype=np.float64)
    time = np.asarray(time, dtype=np.float64)
    period = np.asarray(period, dtype=np.float64)
    lock = lock_time_periods(error, time, period, threshold, hold_periods, start_time)
    with np.errstate(invalid="ignore", divide="ignore"):
        periods = (time - start_time) / period[..., None]  # (..., T)
        end = np.where(np.isnan(lock), np.inf, lock)[..., None]
        before_lock = (periods < end) & np.isfinite(error)
        peak = np.argmax(np.where(before_lock, error, -np.inf), axis=-1)[..., None]
        after_peak = np.arange(error.shape[-1]) >= peak
        use = before_lock & after_peak & (error > CONTRACTION_ERROR_FLOOR_RAD)
        log_error = np.log(np.where(use, error, 1.0))
        count = use.sum(axis=-1)
        weight = use.astype(np.float64)
        mean_x = (weight * periods).sum(axis=-1) / count
        mean_y = (weight * log_error).sum(axis=-1) / count
        dx = np.where(use, periods - mean_x[..., None], 0.0)
        slope = (dx * (log_error - mean_y[..., None])).sum(axis=-1) / (dx * dx).sum(axis=-1)
        span = np.where(use, periods, -np.inf).max(axis=-1) - np.where(use, periods, np.inf).min(axis=-1)
    ok = (count >= CONTRACTION_MIN_SAMPLES) & (span >= CONTRACTION_MIN_PERIODS) & np.isfinite(slope)
    return np.where(ok, np.exp(np.where(ok, slope, 0.0)), np.nan)

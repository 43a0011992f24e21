"""Gait statistics of simulated trials: phase locking, speed, posture, slip, falls.

Observation dict (one trial; a batch adds a leading axis B to every array, ``time`` may stay
(T,)). Segment 0 is the head; leg index 0 is the left leg, 1 the right.

=============  ================  ===========================================================
key            shape             meaning
=============  ================  ===========================================================
``time``       (T,)              s, uniformly sampled
``seg_pos``    (T, N, 3)         m, world positions of the segment frames
``seg_zaxis``  (T, N, 3)         world z-axis of each segment frame (unit)
``foot_pos``   (T, N, 2, 3)      m, world foot tip positions
``yaw``        (T, N)            rad, backbone yaw motor angles
``roll``       (T, N, 2)         rad, leg roll motor angles
``contact``    (T, N, 2)         bool, foot contact
``ground_z``   (T,)              m, terrain height under the body centroid (NaN: no ground)
``diverged``   (T,) or ()        bool, true from the step the trial diverged on (after it the
                                 data are frozen copies), or one flag per trial; a (T,)
                                 ``diverged_series`` takes precedence when present
=============  ================  ===========================================================

Time: the simulator's time axis starts one sample interval after the trial's start t = 0;
lock times are counted from ``start_time`` (default 0) and transients end at
``start_time + transient_s``.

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
from collections.abc import Sequence

import numpy as np

from segwalk_mjx.metrics.body_frame import body_frame, posture
from segwalk_mjx.metrics.phaser import DEFAULT_ORDER, Phaser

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

DEFAULT_LOCK_THRESHOLD_RAD = 0.3
DEFAULT_LOCK_MAX_FRACTION = 0.1  # share of each period the error may spend above the threshold
DEFAULT_HOLD_PERIODS = 3.0
DEFAULT_STEADY_PERIODS = 3.0
DEFAULT_TRANSIENT_S = 2.0
# Fall criterion: body height below this fraction of nominal for at least this long, or the
# body frame tilted beyond this angle in pitch or roll at any sample.
DEFAULT_FALL_HEIGHT_FRACTION = 0.5
DEFAULT_FALL_DURATION_S = 0.5
DEFAULT_FALL_TILT_RAD = np.deg2rad(60.0)
# Contraction-rate fit: errors below this floor are left out of the log fit (log of ~0 is
# dominated by estimation noise), and at least this much pre-lock data is needed.
CONTRACTION_ERROR_FLOOR_RAD = 1e-3
CONTRACTION_MIN_PERIODS = 0.25
CONTRACTION_MIN_SAMPLES = 5

SUMMARY_KEYS = (
    "speed_mps",
    "speed_body_lengths_per_period",
    "heading_drift_rad",
    "period_s",
    "lock_time_periods",
    "steady_error_mean_rad",
    "steady_error_std_rad",
    "steady_error_hilbert_rad",
    "steady_phase_difference_rad",
    "neighbour_plv",
    "contraction_rate",
    "height_mean_m",
    "height_std_m",
    "pitch_mean_rad",
    "pitch_std_rad",
    "pitch_maxabs_rad",
    "roll_mean_rad",
    "roll_std_rad",
    "roll_maxabs_rad",
    "foot_slip_mps",
    "contact_fraction",
    "fell",
    "diverged",
)
_BOOL_KEYS = ("fell", "diverged")


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to (-pi, pi]."""
    wrapped = np.angle(np.exp(1j * np.asarray(angle, dtype=np.float64)))
    return np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)


def _time_axis(time: np.ndarray) -> np.ndarray:
    """A shared (T,) time axis from (T,) or (B, T) input (rows must agree)."""
    time = np.asarray(time, dtype=np.float64)
    if time.ndim == 1:
        return time
    flat = time.reshape(-1, time.shape[-1])
    if not np.allclose(flat, flat[:1], equal_nan=True):
        raise ValueError("batched trials must share one time axis")
    return flat[0]


# ----------------------------------------------------------------------------------------------
# Signals and phase differences.


def segment_signals(obs: dict) -> np.ndarray:
    """The paper's 7-D per-segment signal.

    Foot positions are taken relative to their segment and expressed along the body frame's
    forward (x) and up (z) axes, so walking drift and heading changes do not enter.

    Args:
        obs: observation dict (see module docstring); uses ``seg_pos`` (..., T, N, 3),
            ``seg_zaxis`` (..., T, N, 3), ``foot_pos`` (..., T, N, 2, 3) m, ``yaw`` (..., T, N)
            rad and ``roll`` (..., T, N, 2) rad.

    Returns:
        (..., N, 7, T) signals, channels in :data:`SIGNAL_CHANNELS` order: left foot x (m),
        left foot z (m), right foot x (m), right foot z (m), yaw (rad), left roll (rad), right
        roll (rad).
    """
    seg_pos = np.asarray(obs["seg_pos"], dtype=np.float64)
    foot_pos = np.asarray(obs["foot_pos"], dtype=np.float64)
    yaw = np.asarray(obs["yaw"], dtype=np.float64)
    roll = np.asarray(obs["roll"], dtype=np.float64)
    _, x_axis, _, z_axis = body_frame(seg_pos, np.asarray(obs["seg_zaxis"], dtype=np.float64))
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
    rate = (phase - phase.mean(axis=-1, keepdims=True)) @ centred_time / (centred_time @ centred_time)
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


# ----------------------------------------------------------------------------------------------
# Locomotion statistics.


def forward_speed(origin: np.ndarray, x_axis: np.ndarray, time: np.ndarray) -> np.ndarray:
    """Net forward speed of the body centroid.

    Net horizontal displacement of the body origin, projected on the mean horizontal forward
    direction over the record, divided by the duration. Negative when walking backwards.

    Args:
        origin: (..., T, 3) body frame origin (m).
        x_axis: (..., T, 3) body forward axis (unit).
        time: (T,) s.

    Returns:
        (...) speed (m/s).
    """
    origin = np.asarray(origin, dtype=np.float64)
    heading = np.asarray(x_axis, dtype=np.float64)[..., :2]
    heading = heading / np.maximum(np.linalg.norm(heading, axis=-1, keepdims=True), 1e-12)
    mean_heading = heading.mean(axis=-2)
    mean_heading = mean_heading / np.maximum(np.linalg.norm(mean_heading, axis=-1, keepdims=True), 1e-12)
    displacement = origin[..., -1, :2] - origin[..., 0, :2]
    return np.einsum("...i,...i->...", displacement, mean_heading) / (time[-1] - time[0])


def heading_drift(heading: np.ndarray, time: np.ndarray) -> np.ndarray:
    """Change of heading over the record.

    Least-squares slope of the unwrapped heading times the duration: the body frame's heading
    wobbles within each stride, so end-minus-start would mostly measure the stride phase.

    Args:
        heading: (..., T) body heading (rad).
        time: (T,) s.

    Returns:
        (...) heading change (rad), counter-clockwise positive.
    """
    unwrapped = np.unwrap(np.asarray(heading, dtype=np.float64), axis=-1)
    centred_time = time - time.mean()
    slope = (unwrapped - unwrapped.mean(axis=-1, keepdims=True)) @ centred_time / (centred_time @ centred_time)
    return slope * (time[-1] - time[0])


def foot_slip(foot_pos: np.ndarray, contact: np.ndarray, time: np.ndarray) -> np.ndarray:
    """Mean horizontal speed of feet while in contact.

    Uses every sample interval during which a foot is in contact at both ends.

    Args:
        foot_pos: (..., T, N, 2, 3) foot tip positions (m).
        contact: (..., T, N, 2) bool foot contact.
        time: (T,) s.

    Returns:
        (...) mean slip speed (m/s); NaN when no foot is ever in contact over an interval.
    """
    foot_pos = np.asarray(foot_pos, dtype=np.float64)
    contact = np.asarray(contact, dtype=bool)
    dt = np.diff(time)[:, None, None]  # (T-1, 1, 1)
    speed = np.linalg.norm(np.diff(foot_pos[..., :2], axis=-4), axis=-1) / dt  # (..., T-1, N, 2)
    both = contact[..., 1:, :, :] & contact[..., :-1, :, :]
    count = both.sum(axis=(-3, -2, -1))
    total = np.where(both, speed, 0.0).sum(axis=(-3, -2, -1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan)


def fell(
    height: np.ndarray,
    pitch: np.ndarray,
    roll: np.ndarray,
    time: np.ndarray,
    nominal_height: float,
    height_fraction: float = DEFAULT_FALL_HEIGHT_FRACTION,
    min_duration_s: float = DEFAULT_FALL_DURATION_S,
    max_tilt_rad: float = DEFAULT_FALL_TILT_RAD,
) -> np.ndarray:
    """Whether the body fell.

    A trial fell if its body height stayed below ``height_fraction * nominal_height`` for at
    least ``min_duration_s`` without interruption, or if ``|pitch|`` or ``|roll|`` of the body
    frame exceeded ``max_tilt_rad`` at any sample. NaN heights (no ground) never count as low.

    Args:
        height: (..., T) body height above ground (m).
        pitch: (..., T) body pitch (rad).
        roll: (..., T) body roll (rad).
        time: (T,) s.
        nominal_height: standing height of the body origin (m).
        height_fraction: low-height threshold as a fraction of ``nominal_height``.
        min_duration_s: how long the body must stay low (s).
        max_tilt_rad: tilt limit (rad).

    Returns:
        (...) bool.
    """
    height = np.asarray(height, dtype=np.float64)
    low = height < height_fraction * nominal_height
    index = np.arange(low.shape[-1])
    last_high = np.maximum.accumulate(np.where(low, -1, index), axis=-1)
    run_start = np.clip(last_high + 1, 0, low.shape[-1] - 1)
    low_for = np.where(low, time - time[run_start], -np.inf)
    too_low = np.any(low_for >= min_duration_s, axis=-1)
    tilted = np.any((np.abs(pitch) > max_tilt_rad) | (np.abs(roll) > max_tilt_rad), axis=-1)
    return too_low | tilted


def diverged(obs: dict) -> np.ndarray:
    """Whether each trial diverged.

    Reads ``obs['diverged']`` either per sample, (..., T) bool set from the step of divergence
    on, or per trial, (...) bool (the simulator's final flag); a per-sample
    ``obs['diverged_series']`` takes precedence when present.

    Args:
        obs: observation dict with ``seg_pos`` (..., T, N, 3) and ``diverged``.

    Returns:
        (...) bool.
    """
    leading = np.ndim(obs["seg_pos"]) - 3
    flags = np.asarray(obs.get("diverged_series", obs["diverged"]), dtype=bool)
    if flags.ndim == leading + 1:
        return np.any(flags, axis=-1)
    if flags.ndim == leading:
        return flags
    raise ValueError(f"diverged has shape {flags.shape}; expected leading axes {leading} (+ time)")


# ----------------------------------------------------------------------------------------------
# Trial and batch summaries.


def summarize_batch(
    obs: dict,
    phaser: Phaser,
    *,
    nominal_height: float,
    body_length: float,
    transient_s: float = DEFAULT_TRANSIENT_S,
    lock_threshold_rad: float = DEFAULT_LOCK_THRESHOLD_RAD,
    hold_periods: float = DEFAULT_HOLD_PERIODS,
    steady_periods: float = DEFAULT_STEADY_PERIODS,
    fall_height_fraction: float = DEFAULT_FALL_HEIGHT_FRACTION,
    fall_duration_s: float = DEFAULT_FALL_DURATION_S,
    fall_tilt_rad: float = DEFAULT_FALL_TILT_RAD,
    start_time: float = 0.0,
    chunk_trials: int = 256,
    phase_backend: str = "auto",
) -> dict[str, np.ndarray]:
    """Gait statistics of a batch of trials, one record per trial.

    Phase statistics (lock time, contraction) use the whole record, lock times counted from
    ``start_time``; the
    period, steady-state, locomotion and posture statistics use the samples after
    ``transient_s`` (the steady-state error only its last ``steady_periods`` periods); the fall
    criterion uses the whole record. Trials that diverged (or hold non-finite data) get NaN for
    every float metric, ``fell = False`` and ``diverged = True``.

    Args:
        obs: observation dict with a leading batch axis B on every array (``time`` may be (T,)
            or (B, T) with identical rows); see the module docstring. N >= 2.
        phaser: Phaser trained on :func:`segment_signals` at the same sampling rate (e.g. by
            :func:`fit_phaser_from_obs`).
        nominal_height: standing height of the body origin above ground (m), for the fall test.
        body_length: body length (m), for the speed in body lengths per period.
        transient_s: initial time (s) left out of the steady statistics.
        lock_threshold_rad: phase-error threshold of the lock (rad).
        hold_periods: periods the error must stay below the threshold.
        steady_periods: periods at the end over which the steady-state error is taken.
        fall_height_fraction: see :func:`fell`.
        fall_duration_s: see :func:`fell`.
        fall_tilt_rad: see :func:`fell`.
        start_time: trial start (s) that lock times are counted from; the simulator's time
            axis starts one sample interval after t = 0.
        chunk_trials: trials processed at once (bounds memory: the float64 signals of a chunk
            take ``chunk_trials * N * 7 * T * 8`` bytes, several times over in temporaries).
        phase_backend: backend of :meth:`Phaser.phase_batch` (``"auto"``, ``"jax"``,
            ``"numpy"``).

    Returns:
        dict of (B,) arrays keyed by :data:`SUMMARY_KEYS`: ``speed_mps``,
        ``speed_body_lengths_per_period``, ``heading_drift_rad``, ``period_s``,
        ``lock_time_periods``, ``steady_error_mean_rad``, ``steady_error_std_rad``,
        ``steady_error_hilbert_rad`` (the steady error of :func:`hilbert_yaw_phases`, the
        estimator cross-check),
        ``steady_phase_difference_rad`` (circular mean of the even/odd difference over the
        steady window), ``neighbour_plv`` (:func:`neighbour_plv` after the transient),
        ``contraction_rate``, ``height_mean_m``, ``height_std_m``, ``pitch_mean_rad``,
        ``pitch_std_rad``, ``pitch_maxabs_rad``, ``roll_mean_rad``, ``roll_std_rad``,
        ``roll_maxabs_rad``, ``foot_slip_mps``, ``contact_fraction`` (share of foot samples in
        contact, the duty factor), ``fell`` (bool), ``diverged`` (bool).
    """
    options = {
        "nominal_height": nominal_height,
        "body_length": body_length,
        "transient_s": transient_s,
        "lock_threshold_rad": lock_threshold_rad,
        "hold_periods": hold_periods,
        "steady_periods": steady_periods,
        "fall_height_fraction": fall_height_fraction,
        "fall_duration_s": fall_duration_s,
        "fall_tilt_rad": fall_tilt_rad,
        "start_time": start_time,
        "phase_backend": phase_backend,
    }
    time = _time_axis(obs["time"])
    seg_pos = np.asarray(obs["seg_pos"], dtype=np.float64)
    if seg_pos.ndim != 4:
        raise ValueError("summarize_batch expects seg_pos of shape (B, T, N, 3)")
    batch = seg_pos.shape[0]
    if batch > chunk_trials:
        chunks = []
        for start in range(0, batch, chunk_trials):
            part = {key: _batch_slice(value, batch, start, start + chunk_trials) for key, value in obs.items()}
            part["time"] = time
            chunks.append(_summarize_chunk(part, phaser, **options))
        return {key: np.concatenate([c[key] for c in chunks]) for key in SUMMARY_KEYS}
    return _summarize_chunk(obs, phaser, **options)


def _batch_slice(value, batch: int, start: int, stop: int):
    """``value[start:stop]`` for arrays with a leading batch axis; anything else unchanged."""
    array = np.asarray(value)
    return array[start:stop] if array.ndim >= 1 and array.shape[0] == batch else value


def _summarize_chunk(
    obs: dict,
    phaser: Phaser,
    *,
    nominal_height: float,
    body_length: float,
    transient_s: float,
    lock_threshold_rad: float,
    hold_periods: float,
    steady_periods: float,
    fall_height_fraction: float,
    fall_duration_s: float,
    fall_tilt_rad: float,
    start_time: float,
    phase_backend: str,
) -> dict[str, np.ndarray]:
    """:func:`summarize_batch` on one chunk of trials."""
    time = _time_axis(obs["time"])
    seg_pos = np.asarray(obs["seg_pos"], dtype=np.float64)
    batch, samples, num_segments, _ = seg_pos.shape
    if num_segments < 2:
        raise ValueError("gait statistics need N >= 2 segments")
    steady = time >= start_time + transient_s
    if steady.sum() < 2:
        raise ValueError("transient_s leaves fewer than 2 samples")

    signals = segment_signals(obs)  # (B, N, 7, T)
    bad = diverged(obs) | ~np.all(np.isfinite(signals), axis=(1, 2, 3))
    bad |= ~np.all(np.isfinite(seg_pos), axis=(1, 2, 3))
    signals[bad] = 0.0  # keeps the batched transform free of NaN; results are discarded
    phases = phaser.phase_batch(signals.reshape(batch * num_segments, *signals.shape[2:]), backend=phase_backend)
    phases = phases.reshape(batch, num_segments, samples)

    difference = even_odd_phase_difference(phases)  # (B, T)
    error = phase_error(difference)
    period = np.median(gait_period(phases[..., steady], time[steady]), axis=-1)
    lock = lock_time_periods(error, time, period, lock_threshold_rad, hold_periods, start_time)
    steady_mean, steady_std = steady_state_error(error, time, period, steady_periods)
    hilbert_error = phase_error(even_odd_phase_difference(hilbert_yaw_phases(obs["yaw"])))
    steady_hilbert, _ = steady_state_error(hilbert_error, time, period, steady_periods)
    in_window = _window_mask(time, period, steady_periods)
    steady_phasor = np.sum(np.where(in_window, np.exp(1j * difference), 0.0), axis=-1)
    steady_difference = np.where(in_window.any(axis=-1), np.angle(steady_phasor), np.nan)
    contraction = contraction_rate(error, time, period, lock_threshold_rad, hold_periods, start_time)

    ground_z = np.broadcast_to(np.asarray(obs["ground_z"], dtype=np.float64), (batch, samples))
    seg_zaxis = np.asarray(obs["seg_zaxis"], dtype=np.float64)
    pose = posture(seg_pos, seg_zaxis, ground_z)  # (B, T) each
    origin, x_axis, _, _ = body_frame(seg_pos[:, steady], seg_zaxis[:, steady])
    foot_pos = np.asarray(obs["foot_pos"], dtype=np.float64)
    contact = np.asarray(obs["contact"], dtype=bool)
    speed = forward_speed(origin, x_axis, time[steady])

    record = {
        "speed_mps": speed,
        "speed_body_lengths_per_period": speed * period / body_length,
        "heading_drift_rad": heading_drift(pose["heading"][:, steady], time[steady]),
        "period_s": period,
        "lock_time_periods": lock,
        "steady_error_mean_rad": steady_mean,
        "steady_error_std_rad": steady_std,
        "steady_error_hilbert_rad": steady_hilbert,
        "steady_phase_difference_rad": _wrap(steady_difference),
        "neighbour_plv": neighbour_plv(phases[..., steady]),
        "contraction_rate": contraction,
        "foot_slip_mps": foot_slip(foot_pos[:, steady], contact[:, steady], time[steady]),
        "contact_fraction": contact[:, steady].mean(axis=(1, 2, 3)),
    }
    for name, unit in (("height", "m"), ("pitch", "rad"), ("roll", "rad")):
        values = pose[name][:, steady]
        record[f"{name}_mean_{unit}"] = values.mean(axis=-1)
        record[f"{name}_std_{unit}"] = values.std(axis=-1)
        if name != "height":
            record[f"{name}_maxabs_{unit}"] = np.abs(values).max(axis=-1)
    record["fell"] = fell(
        pose["height"],
        pose["pitch"],
        pose["roll"],
        time,
        nominal_height,
        fall_height_fraction,
        fall_duration_s,
        fall_tilt_rad,
    )
    record["diverged"] = bad
    summary = {}
    for key in SUMMARY_KEYS:
        if key in _BOOL_KEYS:
            summary[key] = np.asarray(record[key], dtype=bool) & (~bad if key == "fell" else True)
        else:
            summary[key] = np.where(bad, np.nan, np.asarray(record[key], dtype=np.float64))
    return summary


def summarize_trial(
    obs: dict,
    phaser: Phaser,
    *,
    nominal_height: float,
    body_length: float,
    transient_s: float = DEFAULT_TRANSIENT_S,
    **options,
) -> dict[str, float]:
    """Gait statistics of one trial as a flat record.

    Args:
        obs: observation dict of one trial (no batch axis); see the module docstring.
        phaser: Phaser trained on :func:`segment_signals` at the same sampling rate.
        nominal_height: standing height of the body origin above ground (m).
        body_length: body length (m).
        transient_s: initial time (s) left out of the steady statistics.
        **options: further keyword arguments of :func:`summarize_batch` (thresholds, fall
            criterion).

    Returns:
        dict keyed by :data:`SUMMARY_KEYS`; floats, except ``fell`` and ``diverged`` (bool).
        A diverged trial has NaN for every float and ``diverged = True``.
    """
    batched = {key: np.asarray(value)[None] for key, value in obs.items()}
    batched["time"] = np.asarray(obs["time"])
    summary = summarize_batch(
        batched,
        phaser,
        nominal_height=nominal_height,
        body_length=body_length,
        transient_s=transient_s,
        **options,
    )
    return {key: bool(value[0]) if key in _BOOL_KEYS else float(value[0]) for key, value in summary.items()}


def fit_phaser_from_obs(
    observations: Sequence[dict],
    order: int = DEFAULT_ORDER,
    *,
    transient_s: float = 0.0,
    start_time: float = 0.0,
    **fit_options,
) -> Phaser:
    """Train one Phaser on the 7-D signals of all segments of the given trials.

    Every segment of every non-diverged trial becomes one training trial of
    :meth:`Phaser.fit` (all segments share one oscillator model, so their phases are
    comparable).

    Args:
        observations: observation dicts, each of one trial or of a batch (leading axis B).
        order: Fourier order of the Phaser.
        transient_s: time (s) after ``start_time`` left out of the training data.
        start_time: trial start (s).
        **fit_options: further keyword arguments of :meth:`Phaser.fit`.

    Returns:
        The trained :class:`Phaser`.

    Raises:
        ValueError: if no non-diverged trial remains.
    """
    trials = []
    for obs in observations:
        time = _time_axis(obs["time"])
        keep = time >= start_time + transient_s
        signals = segment_signals(obs)  # (N, 7, T) or (B, N, 7, T)
        bad = diverged(obs)
        if signals.ndim == 3:
            signals, bad = signals[None], np.atleast_1d(bad)
        for trial_signals, trial_bad in zip(signals, bad, strict=True):
            if trial_bad or not np.all(np.isfinite(trial_signals)):
                continue
            trials.extend(list(trial_signals[..., keep]))
    if not trials:
        raise ValueError("no usable (non-diverged) trial to train the Phaser on")
    return Phaser.fit(trials, order=order, **fit_options)

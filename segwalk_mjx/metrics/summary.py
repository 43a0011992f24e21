"""Per-trial summaries of simulated trials (:func:`summarize_batch`) and the Phaser fit on them.

One record per trial, keyed by :data:`SUMMARY_KEYS`: the statistics of :mod:`.locking` (phase
locking) and :mod:`.locomotion` (speed, posture, falls) on the observation dict of :mod:`.gait`.
"""

from __future__ import annotations

import concurrent.futures
import os
from collections.abc import Sequence

import numpy as np

from segwalk_mjx.metrics.body_frame import body_frame, posture_from_frame
from segwalk_mjx.metrics.defaults import (
    DEFAULT_FALL_DURATION_S,
    DEFAULT_FALL_HEIGHT_FRACTION,
    DEFAULT_FALL_TILT_RAD,
    DEFAULT_HOLD_PERIODS,
    DEFAULT_LOCK_THRESHOLD_RAD,
    DEFAULT_STEADY_PERIODS,
    DEFAULT_TRANSIENT_S,
)
from segwalk_mjx.metrics.locking import (
    _window_mask,
    _wrap,
    contraction_rate,
    even_odd_phase_difference,
    gait_period,
    hilbert_yaw_phases,
    lock_time_periods,
    neighbour_plv,
    phase_error,
    segment_signals,
    steady_state_error,
    worst_pair_error,
)
from segwalk_mjx.metrics.locomotion import diverged, fell, foot_slip, forward_speed, heading_drift
from segwalk_mjx.metrics.phaser import DEFAULT_ORDER, Phaser

SUMMARY_KEYS = (
    "speed_mps",
    "speed_body_lengths_per_period",
    "heading_drift_rad",
    "period_s",
    "lock_time_periods",
    "pair_lock_time_periods",
    "steady_error_mean_rad",
    "steady_pair_error_mean_rad",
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


def _time_axis(time: np.ndarray) -> np.ndarray:
    """A shared (T,) time axis from (T,) or (B, T) input (rows must agree)."""
    time = np.asarray(time, dtype=np.float64)
    if time.ndim == 1:
        return time
    flat = time.reshape(-1, time.shape[-1])
    if not np.allclose(flat, flat[:1], equal_nan=True):
        raise ValueError("batched trials must share one time axis")
    return flat[0]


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
    threads: int | None = None,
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
            or (B, T) with identical rows); see :mod:`.gait`. N >= 2.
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
        threads: chunks summarised at once in threads (numpy and LAPACK release the GIL); None:
            half the host's cores. Each chunk is computed alone either way, so the numbers do
            not depend on it.

    Returns:
        dict of (B,) arrays keyed by :data:`SUMMARY_KEYS`: ``speed_mps``,
        ``speed_body_lengths_per_period``, ``heading_drift_rad``, ``period_s``,
        ``lock_time_periods``, ``pair_lock_time_periods`` and ``steady_pair_error_mean_rad``
        (the same lock rule and steady mean on :func:`worst_pair_error`: every neighbour pair
        in anti-phase, not only the even/odd sums), ``steady_error_mean_rad``, ``steady_error_std_rad``,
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
        parts = []
        for start in range(0, batch, chunk_trials):
            part = {key: _batch_slice(value, batch, start, start + chunk_trials) for key, value in obs.items()}
            part["time"] = time
            parts.append(part)
        workers = min(len(parts), threads if threads is not None else max(1, (os.cpu_count() or 1) // 2))
        if workers > 1:
            with concurrent.futures.ThreadPoolExecutor(workers, thread_name_prefix="segwalk-summary") as pool:
                chunks = list(pool.map(lambda part: _summarize_chunk(part, phaser, **options), parts))
        else:
            chunks = [_summarize_chunk(part, phaser, **options) for part in parts]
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

    seg_zaxis = np.asarray(obs["seg_zaxis"], dtype=np.float64)
    frame = body_frame(seg_pos, seg_zaxis)  # once: the signals, the posture and the speed use it
    signals = segment_signals(obs, frame)  # (B, N, 7, T)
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
    pair_error = worst_pair_error(phases)
    pair_lock = lock_time_periods(pair_error, time, period, lock_threshold_rad, hold_periods, start_time)
    steady_pair_mean, _ = steady_state_error(pair_error, time, period, steady_periods)
    hilbert_error = phase_error(even_odd_phase_difference(hilbert_yaw_phases(obs["yaw"])))
    steady_hilbert, _ = steady_state_error(hilbert_error, time, period, steady_periods)
    in_window = _window_mask(time, period, steady_periods)
    steady_phasor = np.sum(np.where(in_window, np.exp(1j * difference), 0.0), axis=-1)
    steady_difference = np.where(in_window.any(axis=-1), np.angle(steady_phasor), np.nan)
    contraction = contraction_rate(error, time, period, lock_threshold_rad, hold_periods, start_time)

    ground_z = np.broadcast_to(np.asarray(obs["ground_z"], dtype=np.float64), (batch, samples))
    pose = posture_from_frame(frame, ground_z)  # (B, T) each
    origin, x_axis = frame[0][:, steady], frame[1][:, steady]
    foot_pos = np.asarray(obs["foot_pos"], dtype=np.float64)
    contact = np.asarray(obs["contact"], dtype=bool)
    speed = forward_speed(origin, x_axis, time[steady])

    record = {
        "speed_mps": speed,
        "speed_body_lengths_per_period": speed * period / body_length,
        "heading_drift_rad": heading_drift(pose["heading"][:, steady], time[steady]),
        "period_s": period,
        "lock_time_periods": lock,
        "pair_lock_time_periods": pair_lock,
        "steady_error_mean_rad": steady_mean,
        "steady_pair_error_mean_rad": steady_pair_mean,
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
        obs: observation dict of one trial (no batch axis); see :mod:`.gait`.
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

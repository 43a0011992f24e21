"""Gait statistics of simulated trials: phase locking, speed, posture, slip, falls.

The statistics live in three modules, all importable from here as before:

* :mod:`.locking`: the per-segment 7-D signal, phase differences, lock time, steady error,
  contraction rate (and why the lock rule is what it is);
* :mod:`.locomotion`: speed, heading drift, foot slip, the fall test, divergence;
* :mod:`.summary`: :func:`summarize_batch` / :func:`summarize_trial` (one record per trial) and
  :func:`fit_phaser_from_obs`;

their defaults are in :mod:`.defaults`.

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
``ground_z``   (T,)              m, mean terrain height under the N segments (NaN: no ground)
``diverged``   (T,) or ()        bool, true from the step the trial diverged on (after it the
                                 data are frozen copies), or one flag per trial; a (T,)
                                 ``diverged_series`` takes precedence when present
=============  ================  ===========================================================

Time: the simulator's time axis starts one sample interval after the trial's start t = 0;
lock times are counted from ``start_time`` (default 0) and transients end at
``start_time + transient_s``.
"""

from segwalk_mjx.metrics.defaults import (
    DEFAULT_CALIBRATION_TRIALS,
    DEFAULT_FALL_DURATION_S,
    DEFAULT_FALL_HEIGHT_FRACTION,
    DEFAULT_FALL_TILT_RAD,
    DEFAULT_HOLD_PERIODS,
    DEFAULT_LOCK_MAX_FRACTION,
    DEFAULT_LOCK_THRESHOLD_RAD,
    DEFAULT_STEADY_PERIODS,
    DEFAULT_TRANSIENT_S,
)
from segwalk_mjx.metrics.locking import (
    CONTRACTION_ERROR_FLOOR_RAD,
    CONTRACTION_MIN_PERIODS,
    CONTRACTION_MIN_SAMPLES,
    SIGNAL_CHANNELS,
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
from segwalk_mjx.metrics.summary import SUMMARY_KEYS, fit_phaser_from_obs, summarize_batch, summarize_trial

__all__ = [
    "CONTRACTION_ERROR_FLOOR_RAD",
    "CONTRACTION_MIN_PERIODS",
    "CONTRACTION_MIN_SAMPLES",
    "DEFAULT_CALIBRATION_TRIALS",
    "DEFAULT_FALL_DURATION_S",
    "DEFAULT_FALL_HEIGHT_FRACTION",
    "DEFAULT_FALL_TILT_RAD",
    "DEFAULT_HOLD_PERIODS",
    "DEFAULT_LOCK_MAX_FRACTION",
    "DEFAULT_LOCK_THRESHOLD_RAD",
    "DEFAULT_STEADY_PERIODS",
    "DEFAULT_TRANSIENT_S",
    "SIGNAL_CHANNELS",
    "SUMMARY_KEYS",
    "contraction_rate",
    "diverged",
    "even_odd_phase_difference",
    "fell",
    "fit_phaser_from_obs",
    "foot_slip",
    "forward_speed",
    "gait_period",
    "heading_drift",
    "hilbert_yaw_phases",
    "lock_time_periods",
    "neighbour_plv",
    "phase_error",
    "segment_signals",
    "steady_state_error",
    "worst_pair_error",
    "summarize_batch",
    "summarize_trial",
]

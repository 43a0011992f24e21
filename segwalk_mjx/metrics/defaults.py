"""Default settings of the gait metrics, defined once.

The sweep schema (``[metrics]`` of a sweep file), the per-trial statistics (:mod:`.summary`),
the lock statistics (:mod:`.locking`) and the report (results of a sweep whose manifest lacks a
setting) all read them from here.
"""

from __future__ import annotations

import numpy as np

from segwalk_mjx.metrics.phaser import DEFAULT_ORDER

DEFAULT_CALIBRATION_TRIALS = 8  # trials per case the case's Phaser is fitted on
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

# The ``[metrics]`` settings of a sweep with their defaults (``phase_backend`` aside: it changes
# how the numbers are computed, not what they mean).
METRIC_DEFAULTS = {
    "calibration_trials": DEFAULT_CALIBRATION_TRIALS,
    "phaser_order": DEFAULT_ORDER,
    "transient_s": DEFAULT_TRANSIENT_S,
    "lock_threshold_rad": DEFAULT_LOCK_THRESHOLD_RAD,
    "hold_periods": DEFAULT_HOLD_PERIODS,
    "steady_periods": DEFAULT_STEADY_PERIODS,
}

"""Gait metrics: Phaser phase estimation, the virtual body frame O_G and gait statistics."""

from segwalk_mjx.metrics.body_frame import body_frame, posture
from segwalk_mjx.metrics.gait import (
    SIGNAL_CHANNELS,
    SUMMARY_KEYS,
    contraction_rate,
    diverged,
    even_odd_phase_difference,
    fell,
    fit_phaser_from_obs,
    foot_slip,
    forward_speed,
    gait_period,
    heading_drift,
    lock_time_periods,
    neighbour_plv,
    phase_error,
    segment_signals,
    steady_state_error,
    summarize_batch,
    summarize_trial,
)
from segwalk_mjx.metrics.phaser import DEFAULT_ORDER, Phaser

__all__ = [
    "DEFAULT_ORDER",
    "SIGNAL_CHANNELS",
    "SUMMARY_KEYS",
    "Phaser",
    "body_frame",
    "contraction_rate",
    "diverged",
    "even_odd_phase_difference",
    "fell",
    "fit_phaser_from_obs",
    "foot_slip",
    "forward_speed",
    "gait_period",
    "heading_drift",
    "lock_time_periods",
    "neighbour_plv",
    "phase_error",
    "posture",
    "segment_signals",
    "steady_state_error",
    "summarize_batch",
    "summarize_trial",
]

"""Gait metrics on real rollouts: random initial phases on flat ground lock to anti-phase."""

import numpy as np

from segwalk_mjx.metrics import even_odd_phase_difference, fit_phaser_from_obs, phase_error, summarize_batch
from segwalk_mjx.model import dims


def test_phase_error_decays_and_locks_on_flat_ground(flat_run):
    phaser = fit_phaser_from_obs([flat_run], transient_s=2.0)
    summary = summarize_batch(
        flat_run,
        phaser,
        nominal_height=dims.unloaded_height(dims.NOMINAL_STANCE_ROLL),
        body_length=3 * dims.SEGMENT_SPACING,
    )
    lock = summary["lock_time_periods"]
    print(
        "lock time (periods)",
        lock,
        "steady error (rad)",
        summary["steady_error_mean_rad"],
        "period (s)",
        summary["period_s"],
        "speed (m/s)",
        summary["speed_mps"],
    )
    assert np.isfinite(lock).sum() >= 3, lock  # most trials lock
    assert (summary["steady_error_mean_rad"] < 0.3).all()
    assert not summary["fell"].any() and not summary["diverged"].any()
    assert (summary["speed_mps"] > 0.06).all()
    # the error decays: mean over the first second above the mean over the last three seconds
    from segwalk_mjx.metrics import segment_signals

    sig = segment_signals(flat_run)  # (B, N, 7, T)
    b, n = sig.shape[:2]
    phases = phaser.phase_batch(sig.reshape(b * n, 7, -1)).reshape(b, n, -1)
    err = phase_error(even_odd_phase_difference(phases))
    early, late = err[:, :25].mean(), err[:, -75:].mean()
    assert late < 0.5 * early or late < 0.1, (early, late)

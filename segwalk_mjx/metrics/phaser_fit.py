"""Training of a Phaser (:meth:`.Phaser.fit`): steps 1-6 of :mod:`.phaser`'s docstring, numpy on the host."""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from segwalk_mjx.metrics.phaser_transforms import (
    _analytic_padded,
    _channel_features,
    _channel_units,
    _correction,
    _density_coefficients,
    _unit,
    _unwrapped_angle,
    _zscore,
)

# Hysteresis of the Poincare section, as a fraction of the section signal's std.
SECTION_HYSTERESIS = 0.1


def fit_parameters(
    trials: Sequence[np.ndarray],
    order: int,
    *,
    trim_cycles: float,
    pad_fraction: float,
    remove_row_mean: bool,
    detrend: bool,
    rate_tolerance: float,
) -> dict:
    """The fields of a trained :class:`.Phaser`; arguments, errors and warnings as :meth:`.Phaser.fit`."""
    trials = [np.asarray(trial, dtype=np.float64) for trial in trials]
    if not trials:
        raise ValueError("Phaser.fit needs at least one trial")
    if any(trial.ndim != 2 for trial in trials):
        raise ValueError("each trial must have shape (D, T)")
    num_channels = trials[0].shape[0]
    if any(trial.shape[0] != num_channels for trial in trials):
        raise ValueError("all trials must have the same number of channels D")
    if any(trial.shape[1] < 16 for trial in trials):
        raise ValueError("each trial needs at least 16 samples")
    if any(not np.all(np.isfinite(trial)) for trial in trials):
        raise ValueError("training data must be finite")
    if order < 1:
        raise ValueError("order must be >= 1")

    # 1. Pooled z-score.
    pooled = np.concatenate(trials, axis=1)
    mean = pooled.mean(axis=1)
    std = pooled.std(axis=1)
    active = std > 1e-12 * max(float(std.max()), 1e-300)
    if not np.any(active):
        raise ValueError("no channel varies: cannot estimate a phase")
    scale = np.where(active, std, 1.0)

    def zscore(trial: np.ndarray) -> np.ndarray:
        return _zscore(trial, mean, scale, active, remove_row_mean, np)

    def active_index() -> np.ndarray:
        return np.nonzero(active)[0]

    zs = [zscore(trial) for trial in trials]
    # 2. Per-channel protophases (analytic signal of the padded, centred channel).
    analytics = [_analytic_padded(z[None], active_index(), pad_fraction, np, detrend)[0] for z in zs]
    protophases = [_unwrapped_angle(a) for a in analytics]  # (D, T) each
    total_advance = sum(theta[:, -1] - theta[:, 0] for theta in protophases)
    total_samples = sum(theta.shape[1] - 1 for theta in protophases)
    rate = total_advance / total_samples  # rad/sample per channel
    flip = np.where(rate < 0, -1.0, 1.0)
    abs_rate = np.abs(rate)
    median_rate = float(np.median(abs_rate[active]))
    if not median_rate > 0:
        raise ValueError("channels do not oscillate: cannot estimate a phase")
    consistent = (abs_rate < rate_tolerance * median_rate) & (abs_rate > median_rate / rate_tolerance)
    if np.any(active & ~consistent):
        warnings.warn(
            f"Phaser.fit: channels {np.nonzero(active & ~consistent)[0].tolist()} wind at a "
            "rate unlike the others and are switched off",
            RuntimeWarning,
            stacklevel=3,
        )
    samples_per_cycle = 2.0 * np.pi / median_rate
    if np.any(active & ~consistent):
        # Redo the transforms without the switched-off channels, exactly as evaluation will.
        active = active & consistent
        zs = [zscore(trial) for trial in trials]
        analytics = [_analytic_padded(z[None], active_index(), pad_fraction, np, detrend)[0] for z in zs]
        protophases = [_unwrapped_angle(a) for a in analytics]

    # Interior of each trial (edge cycles dropped from every fit).
    interiors = []
    for theta in protophases:
        n = theta.shape[1]
        trim = int(min(round(trim_cycles * samples_per_cycle), n // 4))
        interiors.append((trim, n - trim))

    # 3. Poincare section: upward zero crossing of the first principal component.
    interior_z = np.concatenate([z[:, a:b] for z, (a, b) in zip(zs, interiors, strict=True)], axis=1)
    covariance = np.cov(interior_z[active])
    covariance = np.atleast_2d(covariance)
    _, vectors = np.linalg.eigh(covariance)
    principal = vectors[:, -1]
    principal = principal * np.sign(principal[np.argmax(np.abs(principal))])
    section_weights = np.zeros(num_channels)
    section_weights[active] = principal
    hysteresis = SECTION_HYSTERESIS * float(np.std(section_weights @ interior_z))
    crossings = [
        _section_crossings(section_weights @ z, hysteresis, a, b) for z, (a, b) in zip(zs, interiors, strict=True)
    ]
    if sum(c.size for c in crossings) == 0:
        warnings.warn(
            "Phaser.fit: no Poincare section crossing found; phase offsets set to 0",
            RuntimeWarning,
            stacklevel=3,
        )
    # The density fits below need whole cycles: a partial cycle over-weights part of the
    # cycle by about 1 / (cycles in the trial). Cut each trial from its first to its last
    # section crossing (trials with fewer than 2 crossings keep their trimmed interior).
    interiors = [
        (int(np.ceil(c[0])), int(np.floor(c[-1])) + 1) if c.size >= 2 else interval
        for c, interval in zip(crossings, interiors, strict=True)
    ]

    flipped = [flip[:, None] * theta for theta in protophases]
    channel_offset = np.array(
        [
            _circular_mean(
                np.concatenate(
                    [_interp_rows(theta[d : d + 1], c)[0] for theta, c in zip(flipped, crossings, strict=True)]
                )
            )
            for d in range(num_channels)
        ]
    )
    channel_offset[~active] = 0.0

    # 4. Per-channel Fourier correction from the pooled density of the protophase.
    units = [_channel_units(a, flip, channel_offset) for a in analytics]  # exp(i theta_d)
    interior_units = np.concatenate([u[:, a:b] for u, (a, b) in zip(units, interiors, strict=True)], axis=1)
    channel_coefficients = _density_coefficients(interior_units, order)
    channel_coefficients[~active] = 0.0

    # 5. Combine channels by PCA of [rho cos phi; rho sin phi].
    features = [_channel_features(a, u, channel_coefficients, active) for a, u in zip(analytics, units, strict=True)]
    interior_features = np.concatenate([f[:, a:b] for f, (a, b) in zip(features, interiors, strict=True)], axis=1)
    projector_mean = interior_features.mean(axis=1)
    _, vectors = np.linalg.eigh(np.cov(interior_features))
    projector = vectors[:, -1] + 1j * vectors[:, -2]
    combined = [projector @ (f - projector_mean[:, None]) for f in features]
    advance = sum(_unwrapped_angle(c)[-1] - _unwrapped_angle(c)[0] for c in combined)
    if advance < 0:
        projector = np.conj(projector)
        combined = [np.conj(c) for c in combined]
    combined_units = [_unit(c) for c in combined]
    final_coefficients = _density_coefficients(
        np.concatenate([u[a:b] for u, (a, b) in zip(combined_units, interiors, strict=True)]), order
    )

    # 6. Phase 0 at the Poincare section.
    phases_no_offset = [
        _unwrapped_angle(c) + _correction(u, final_coefficients) for c, u in zip(combined, combined_units, strict=True)
    ]
    final_offset = _circular_mean(
        np.concatenate([_interp_rows(p[None], c)[0] for p, c in zip(phases_no_offset, crossings, strict=True)])
    )
    return dict(
        mean=mean,
        scale=scale,
        active=active,
        flip=flip,
        channel_offset=channel_offset,
        channel_coefficients=channel_coefficients,
        projector=projector,
        projector_mean=projector_mean,
        final_coefficients=final_coefficients,
        final_offset=final_offset,
        section_weights=section_weights,
        order=int(order),
        pad_fraction=float(pad_fraction),
        remove_row_mean=bool(remove_row_mean),
        detrend=bool(detrend),
        samples_per_cycle=float(samples_per_cycle),
    )


def _circular_mean(angles: np.ndarray) -> float:
    """Circular mean of a 1-D array of angles (rad); 0 for an empty array."""
    if angles.size == 0:
        return 0.0
    return float(np.angle(np.mean(np.exp(1j * angles))))


def _section_crossings(section: np.ndarray, hysteresis: float, start: int, stop: int) -> np.ndarray:
    """Fractional indices of upward zero crossings of ``section`` within [start, stop).

    A crossing counts only if the signal went below ``-hysteresis`` since the previous counted
    crossing, so noise chatter around zero yields one crossing per cycle.

    Args:
        section: (T,) real section signal.
        hysteresis: positive threshold in the units of ``section``.
        start: first sample considered.
        stop: one past the last sample considered.

    Returns:
        (C,) float indices t + fraction where the signal crosses zero upward.
    """
    s = section[start:stop]
    candidates = np.nonzero((s[:-1] < 0) & (s[1:] >= 0))[0]
    crossings = []
    armed_from = 0  # the signal must dip below -hysteresis in s[armed_from : candidate + 1]
    for k in candidates:
        if np.any(s[armed_from : k + 1] < -hysteresis):
            fraction = -s[k] / (s[k + 1] - s[k])
            crossings.append(start + k + fraction)
            armed_from = k + 1
    return np.asarray(crossings, dtype=np.float64)


def _interp_rows(values: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Linear interpolation of each row of ``values`` (R, T) at fractional ``positions`` (C,)."""
    lower = np.floor(positions).astype(np.intp)
    upper = np.minimum(lower + 1, values.shape[-1] - 1)
    weight = positions - lower
    return (1.0 - weight) * values[:, lower] + weight * values[:, upper]

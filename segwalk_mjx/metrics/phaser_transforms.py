"""The Phaser's vectorised arithmetic, shared by training (:mod:`.phaser_fit`) and evaluation.

Every function takes the array module ``xp`` (numpy or jax.numpy) so that training (numpy,
float64) and evaluation (jax.jit or numpy) run the very same arithmetic. Padding by periodic
continuation and the one-period local detrend are explained in :mod:`.phaser`'s docstring
("Edge effects", "Transients and the local detrend").
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.fft


def _fft_module(xp):
    """FFT functions for ``xp``: scipy.fft for numpy, jax.numpy.fft for jax."""
    return scipy.fft if xp is np else xp.fft


def _hilbert_gain(n: int) -> np.ndarray:
    """(n,) spectral gain turning a real signal's FFT into its analytic signal's FFT."""
    gain = np.zeros(n)
    gain[0] = 1.0
    gain[1 : (n + 1) // 2] = 2.0
    if n % 2 == 0:
        gain[n // 2] = 1.0
    return gain


def _analytic_unpadded(z, xp=np):
    """Analytic signal along the last axis, no padding.

    Args:
        z: (..., T) real signal.
        xp: array module.

    Returns:
        (..., T) complex analytic signal ``z + i H[z]``.
    """
    fft = _fft_module(xp)
    return fft.ifft(fft.fft(z, axis=-1) * _hilbert_gain(z.shape[-1]), axis=-1)


def _winding_rate(analytic, start: int, stop: int, xp=np):
    """Mean protophase advance per sample of ``analytic[..., start:stop]`` (rad/sample)."""
    seg = analytic[..., start:stop]
    increments = xp.angle(seg[..., 1:] * xp.conj(seg[..., :-1]))
    return increments.mean(axis=-1)


def _row_periods(z, active_index: np.ndarray, xp=np):
    """Period of each row in samples, from the winding rate of an unpadded Hilbert pass.

    Args:
        z: (M, D, T) z-scored signals.
        active_index: (Da,) int indices of the channels that take part.
        xp: array module.

    Returns:
        (M,) period in samples; NaN or inf where no rate could be measured.
    """
    n = z.shape[-1]
    quarter = n // 4
    rate = _winding_rate(_analytic_unpadded(z[:, active_index], xp), quarter, n - quarter, xp)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows (diverged data)
        median_rate = xp.nanmedian(rate, axis=-1)
        return 2.0 * np.pi / median_rate


def _pad_source_index(n: int, pad: int, periods, xp=np):
    """Fractional source index of every padded sample.

    Args:
        n: record length T.
        pad: samples added at each end.
        periods: (M,) period in samples (NaN or out of range selects reflection).
        xp: array module.

    Returns:
        (M, T + 2 pad) float source positions in [0, T - 1].
    """
    t = xp.arange(-pad, n + pad, dtype=periods.dtype)[None, :]
    period = periods[:, None]
    periodic_ok = xp.isfinite(period) & (period >= 4.0) & (period <= n - 2.0)
    safe_period = xp.where(periodic_ok, period, 1.0)
    # Periodic continuation: before the record repeat the first period, after it the last.
    left = t + safe_period * xp.ceil(-t / safe_period)
    right = t - safe_period * xp.ceil((t - (n - 1)) / safe_period)
    periodic = xp.where(t < 0, left, xp.where(t > n - 1, right, t))
    # Even reflection without repeating the edge sample (numpy.pad mode 'reflect').
    reflected = xp.where(t < 0, -t, xp.where(t > n - 1, 2.0 * (n - 1) - t, t))
    source = xp.where(periodic_ok, periodic, reflected)
    return xp.clip(source, 0.0, n - 1.0)


def _pad_length(n: int, pad_fraction: float) -> int:
    """Samples padded at each end of a record of length ``n``."""
    return int(max(0, min(int(np.ceil(pad_fraction * n)), n - 1)))


def _local_mean(z, periods, xp=np):
    """Mean of each row over the one-period window centred on every sample.

    Windows keep their full length at the record's ends (shifted inward), so a periodic row gives
    its plain mean everywhere. Rows without a usable period get 0.

    Args:
        z: (M, D, T) signals.
        periods: (M,) period in samples (NaN or out of range: no local mean).
        xp: array module.

    Returns:
        (M, D, T) local means.
    """
    m, d, n = z.shape
    period = periods[:, None]
    ok = xp.isfinite(period) & (period >= 4.0) & (period <= n - 2.0)
    width = xp.where(ok, period, 1.0)
    # Sample j covers [j, j + 1); the window [lo, lo + width) is integrated exactly from the
    # linearly interpolated cumulative sum.
    lo = xp.clip(xp.arange(n, dtype=periods.dtype)[None, :] + 0.5 - width / 2.0, 0.0, n - width)
    cumulative = xp.concatenate([xp.zeros((m, d, 1), dtype=z.dtype), xp.cumsum(z, axis=-1)], axis=-1)

    def integral(position):  # (M, T) fractional positions in [0, n]
        lower_f = xp.clip(xp.floor(position), 0.0, n - 1.0)
        weight = (position - lower_f)[:, None, :]
        lower = lower_f.astype(np.int32)
        shape = (m, d, n)
        below = xp.take_along_axis(cumulative, xp.broadcast_to(lower[:, None, :], shape), axis=-1)
        above = xp.take_along_axis(cumulative, xp.broadcast_to(lower[:, None, :] + 1, shape), axis=-1)
        return (1.0 - weight) * below + weight * above

    mean = (integral(lo + width) - integral(lo)) / width[:, None, :]
    return xp.where(ok[:, None, :], mean, 0.0)


def _analytic_padded(z, active_index: np.ndarray, pad_fraction: float, xp=np, detrend: bool = False):
    """Analytic signal of each row, padded by periodic continuation to tame edge effects.

    Args:
        z: (M, D, T) z-scored signals.
        active_index: (Da,) int channels used for the period estimate.
        pad_fraction: pad length at each end as a fraction of T.
        xp: array module.
        detrend: first remove each row's one-period local mean (see :mod:`.phaser`'s docstring).

    Returns:
        (M, D, T) complex analytic signal.
    """
    m, d, n = z.shape
    pad = _pad_length(n, pad_fraction)
    if pad == 0 and not detrend:
        return _analytic_unpadded(z, xp)
    periods = _row_periods(z, active_index, xp)
    if detrend:
        z = z - _local_mean(z, periods, xp)
    if pad == 0:
        return _analytic_unpadded(z, xp)
    source = _pad_source_index(n, pad, periods, xp)  # (M, T + 2 pad)
    lower_f = xp.floor(source)
    weight = (source - lower_f)[:, None, :]
    lower = lower_f.astype(np.int32)
    upper = xp.minimum(lower + 1, n - 1)
    shape = (m, d, n + 2 * pad)
    below = xp.take_along_axis(z, xp.broadcast_to(lower[:, None, :], shape), axis=-1)
    above = xp.take_along_axis(z, xp.broadcast_to(upper[:, None, :], shape), axis=-1)
    padded = (1.0 - weight) * below + weight * above
    return _analytic_unpadded(padded, xp)[..., pad : pad + n]


def _density_coefficients(unit: np.ndarray, order: int) -> np.ndarray:
    """Coefficients ``A_n = S_n / (i n)`` of the protophase-to-phase map, n = 1..order.

    Args:
        unit: (..., S) complex samples ``exp(i theta)`` (unit modulus; zeros are ignored).
        order: Fourier order.

    Returns:
        (..., order) complex.
    """
    valid = np.abs(unit) > 0
    count = np.maximum(valid.sum(axis=-1, keepdims=True), 1)
    power = np.ones_like(unit)
    coefficients = []
    for harmonic in range(1, order + 1):
        power = power * np.conj(unit)  # exp(-i n theta)
        s_n = (power * valid).sum(axis=-1, keepdims=True) / count
        coefficients.append(s_n / (1j * harmonic))
    return np.concatenate(coefficients, axis=-1)


def _correction(unit, coefficients: np.ndarray, xp=np):
    """Fourier correction ``P(theta) = 2 Re sum_n A_n (exp(i n theta) - 1)``.

    Args:
        unit: (..., T) complex ``exp(i theta)``.
        coefficients: (order,) or (D, order) complex ``A_n``; with (D, order), ``unit`` is
            (..., D, T) and channel d uses row d.
        xp: array module.

    Returns:
        (..., T) real correction (rad); ``theta + P(theta)`` is the uniformised phase.
    """
    coefficients = np.asarray(coefficients)
    order = coefficients.shape[-1]
    # Horner: sum_n A_n u^n = u (A_1 + u (A_2 + ... + u A_K)).
    total = coefficients[..., order - 1 : order]
    for harmonic in range(order - 2, -1, -1):
        total = coefficients[..., harmonic : harmonic + 1] + unit * total
    total = unit * total
    return 2.0 * (xp.real(total) - coefficients.sum(axis=-1, keepdims=True).real)


def _unit(values, xp=np):
    """``values / |values|`` with 0 where ``values`` is 0."""
    magnitude = xp.abs(values)
    nonzero = magnitude > 0
    return xp.where(nonzero, values / xp.where(nonzero, magnitude, 1.0), 0.0)


def _unwrapped_angle(values, xp=np):
    """Unwrapped angle along the last axis (rad): angle plus whole turns counted exactly."""
    angle = xp.angle(values)
    turns = xp.round(xp.diff(angle, axis=-1) / (2.0 * np.pi))
    turns = xp.concatenate([xp.zeros_like(angle[..., :1]), xp.cumsum(turns, axis=-1)], axis=-1)
    return angle - 2.0 * np.pi * turns


def _channel_units(analytic, flip: np.ndarray, offset: np.ndarray, xp=np):
    """``exp(i theta_d)`` of each channel's flipped, offset protophase.

    Args:
        analytic: (..., D, T) complex analytic signals.
        flip: (D,) +1 / -1.
        offset: (D,) rad.
        xp: array module.

    Returns:
        (..., D, T) complex of unit modulus (0 where the analytic signal is 0).
    """
    unit = _unit(analytic, xp)
    unit = xp.where(flip[:, None] < 0, xp.conj(unit), unit)
    return unit * np.exp(-1j * offset)[:, None]


def _channel_features(analytic, units, coefficients: np.ndarray, active: np.ndarray, xp=np):
    """Stacked ``[rho_d cos phi_d; rho_d sin phi_d]`` of the corrected channel phases.

    Args:
        analytic: (..., D, T) complex analytic signals (amplitude ``rho_d``).
        units: (..., D, T) ``exp(i theta_d)``.
        coefficients: (D, order) complex correction coefficients.
        active: (D,) bool; inactive channels give zero rows.
        xp: array module.

    Returns:
        (..., 2 D, T) real features (cosine rows first, then sine rows).
    """
    rotated = units * xp.exp(1j * _correction(units, coefficients, xp))
    rotated = rotated * (xp.abs(analytic) * active[:, None].astype(np.float64))
    return xp.concatenate([xp.real(rotated), xp.imag(rotated)], axis=-2)


def _zscore(x, mean, scale, active, remove_row_mean: bool, xp=np):
    """Z-score channels with the training statistics; switched-off channels become 0.

    Args:
        x: (..., D, T) raw signals.
        mean: (D,) training means.
        scale: (D,) training standard deviations.
        active: (D,) bool channels in use.
        remove_row_mean: also remove each row's own mean (see :meth:`Phaser.fit`).
        xp: array module.

    Returns:
        (..., D, T) z-scored signals.
    """
    z = xp.where(active[:, None], (x - mean[:, None]) / scale[:, None], 0.0)
    if remove_row_mean:
        z = z - z.mean(axis=-1, keepdims=True)
    return z


def _evaluate(x, params: dict, xp=np):
    """Phase of (M, D, T) records from trained parameters (see :meth:`Phaser.phase_batch`)."""
    active = params["active"]
    z = _zscore(x, params["mean"], params["scale"], active, params["remove_row_mean"], xp)
    analytic = _analytic_padded(z, np.nonzero(active)[0], params["pad_fraction"], xp, params["detrend"])
    units = _channel_units(analytic, params["flip"], params["channel_offset"], xp)
    features = _channel_features(analytic, units, params["channel_coefficients"], active, xp)
    combined = xp.einsum("k,mkt->mt", params["projector"], features)
    combined = combined - params["projector"] @ params["projector_mean"]
    phase = _unwrapped_angle(combined, xp)
    phase = phase + _correction(_unit(combined, xp), params["final_coefficients"], xp)
    return phase - params["final_offset"]

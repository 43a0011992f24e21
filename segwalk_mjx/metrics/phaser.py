"""Phaser: phase estimation of a noisy multivariate oscillator (Revzen & Guckenheimer 2008).

Reference: S. Revzen and J. M. Guckenheimer, "Estimating the phase of synchronized oscillators",
Phys. Rev. E 78, 051907 (2008). This is an independent implementation written from the algorithm
as described in the paper and in ``NOTES.md`` section 4; no code of the GPL implementations was
used.

Algorithm (training, :meth:`Phaser.fit`, numpy on the host):

1. Z-score each channel with a mean and a standard deviation pooled over all samples of all
   trials (plain std; constant channels are switched off).
2. Per channel, the protophase is the angle of the analytic signal (Hilbert transform) of the
   locally centred channel (see "Transients" below). Channels whose protophase decreases are
   flipped; channels whose mean winding rate disagrees with the others (e.g. a channel dominated
   by its second harmonic, which winds twice per cycle) are switched off, because their
   protophase is not a function of the phase.
3. A Poincare section, the upward zero crossing of the first principal component of the
   z-scored channels (with hysteresis against noise), sets each channel's protophase offset so
   that all channels read about 0 at the section.
4. Per channel a Fourier-series correction of order ``order`` makes the protophase advance
   uniformly in time: if the true phase advances uniformly, the time density of protophase
   samples is proportional to d(phase)/d(protophase), so the phase is the integral of the
   density, ``phi = theta + sum_{n != 0, |n| <= order} S_n (exp(i n theta) - 1) / (i n)`` with
   ``S_n = mean_samples exp(-i n theta)`` (Kralemann et al. 2008 use the same transform).
5. The corrected channels are combined: PCA of ``[rho_d cos phi_d; rho_d sin phi_d]`` (``rho_d``
   the analytic amplitude) over all samples; the first two principal directions form one complex
   projector whose output angle is one protophase, corrected once more as in step 4.
6. The result is shifted so that phase 0 is at the Poincare section; the output is the unwrapped
   phase in radians.

Evaluation (:meth:`Phaser.phase`, :meth:`Phaser.phase_batch`) applies the stored means, scales,
flips, offsets, Fourier coefficients and projector to new data, vectorised over a batch axis with
FFT-based Hilbert transforms, in chunks that bound memory: jit-compiled jax (default; float32,
jax's default device) or numpy (float64). Both run the same functions as training.

Default order: ``DEFAULT_ORDER = 6``. Measured on the tests' oscillators (noise 0.05, 1 or 3
training trials of 6-16 cycles), the held-out error is flat within about 3% for orders 3-8,
order 1-2 under-fits the skewed van der Pol cycle (order 1: 0.21 rad against 0.035), and orders
of 12-20 slowly lose accuracy as they fit noise in the density estimate. Order 6 sits in the flat
range and leaves room for the sharper protophase density of a gait whose channels all rest
during static controller states (STAND, SYNC). Each trial should hold at least about 7 cycles;
the density fits use whole cycles only (first to last Poincare crossing of each trial), because
a partial cycle biases the density by about one over the number of cycles.

Edge effects: the Hilbert transform of a finite record is unreliable within about one cycle of
either end. Before the transform each row is padded (``pad_fraction`` of its length on both
sides) by *periodic continuation*: the period in samples is measured from a first, unpadded
Hilbert pass (winding rate over the middle half of the record), and the pad repeats the first
(last) measured period, interpolated at fractional periods. For a locked oscillator this is a
near exact continuation, so the edge error is small (on the tests' oscillators the first and
last eighth of a record have the same error as the middle); where the record is shorter than
about two periods, even reflection (``numpy.pad`` mode ``reflect``) is used instead. Training
additionally drops ``trim_cycles`` (default 0.5) cycles at both ends of each trial from every
fit. For a record whose rhythm changes (a transient), the continuation is only approximate and
the first and last cycle carry larger errors.

Transients and the local detrend (``detrend``, on by default): the Hilbert transform is not
local; its kernel falls off as 1 / t, so a slow drift of a channel's mean in the first cycles (a
leg settling into its stance roll, the body into its height after the drop) leaks into the
quadrature of later cycles as a within-cycle phase ripple that decays over several cycles. On
the 3-segment robot (flat; CPU reference runs from the quick sweep's 8 initial states) it made
a 0.3-0.9 rad ripple in the even/odd phase error, decaying by about 0.7 per cycle, while the
controller's stroke onsets were already locked to one control step and every channel's
waveform had settled; cutting the first 2.5 s off the record removed it, so it was the
estimator's, not the gait's. Before the transform each row therefore has its one-period local
mean removed (a window of the row's own period, kept whole at the ends): a periodic row is
unchanged, a drifting mean never reaches the transform. That took the ripple to 0.04-0.1 rad,
the lock of the two affected trials from 2.6 to 0.9 periods (same lock rule), and the median
steady error from 0.021 to 0.016 rad.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence

import numpy as np
import scipy.fft

DEFAULT_ORDER = 6
DEFAULT_TRIM_CYCLES = 0.5
DEFAULT_PAD_FRACTION = 0.5
# A channel whose winding rate differs from the median channel's by more than this factor is
# switched off (its Hilbert protophase does not wind once per cycle).
DEFAULT_RATE_TOLERANCE = 1.5
# Hysteresis of the Poincare section, as a fraction of the section signal's std.
SECTION_HYSTERESIS = 0.1
# Complex elements per evaluation chunk (bounds memory of phase_batch to a few hundred MB).
_CHUNK_ELEMENTS = 1 << 22


# ----------------------------------------------------------------------------------------------
# Vectorised building blocks. They take the array module ``xp`` (numpy or jax.numpy) so that
# training (numpy, float64) and evaluation (jax.jit or numpy) run the very same arithmetic.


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
        detrend: first remove each row's one-period local mean (see the module docstring).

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


def _resolve_backend(backend: str) -> str:
    """Map ``"auto"`` to ``"jax"`` when jax imports, else ``"numpy"``; validate the name."""
    if backend not in ("auto", "jax", "numpy"):
        raise ValueError(f"unknown backend {backend!r}")
    if backend == "auto":
        try:
            import jax  # noqa: F401
        except ImportError:
            return "numpy"
        return "jax"
    return backend


# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Phaser:
    """A trained phase estimator. Build it with :meth:`Phaser.fit`.

    All fields are plain numpy arrays or scalars, so the estimator can be saved with
    :meth:`to_dict` / :meth:`from_dict` (e.g. through ``np.savez``).

    Attributes:
        mean: (D,) channel means of the training data (signal units).
        scale: (D,) channel standard deviations of the training data (signal units); 1 for
            switched-off channels.
        active: (D,) bool, channels that contribute to the phase.
        flip: (D,) +1 or -1, sign applied to each channel's protophase.
        channel_offset: (D,) rad, protophase of each channel at the Poincare section.
        channel_coefficients: (D, order) complex ``A_n`` of each channel's correction.
        projector: (2 D,) complex, ``u1 + i u2`` of the first two principal directions of
            ``[rho cos phi; rho sin phi]`` (sign chosen so that the phase increases).
        projector_mean: (2 D,) mean of ``[rho cos phi; rho sin phi]`` over the training data.
        final_coefficients: (order,) complex ``A_n`` of the combined protophase's correction.
        final_offset: rad, combined phase at the Poincare section (subtracted).
        section_weights: (D,) first principal direction of the z-scored channels; phase 0 is the
            upward zero crossing of ``section_weights . z``.
        order: Fourier order of the corrections.
        pad_fraction: pad length at each end of a record, fraction of its length.
        remove_row_mean: whether each evaluated row's own mean is removed after z-scoring.
        detrend: whether each row's one-period local mean is removed before the Hilbert
            transform (False in estimators saved before this option existed).
        samples_per_cycle: mean period of the training data in samples (informational).
    """

    mean: np.ndarray
    scale: np.ndarray
    active: np.ndarray
    flip: np.ndarray
    channel_offset: np.ndarray
    channel_coefficients: np.ndarray
    projector: np.ndarray
    projector_mean: np.ndarray
    final_coefficients: np.ndarray
    final_offset: float
    section_weights: np.ndarray
    order: int
    pad_fraction: float
    remove_row_mean: bool
    samples_per_cycle: float
    detrend: bool = False

    def __getstate__(self) -> dict:
        # The compiled jax evaluator is a cache, not state: drop it so the Phaser pickles.
        return {key: value for key, value in self.__dict__.items() if key != "_jitted"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)

    @property
    def num_channels(self) -> int:
        """Number of input channels D."""
        return int(self.mean.shape[0])

    # ------------------------------------------------------------------------------------------
    # Training.

    @classmethod
    def fit(
        cls,
        trials: Sequence[np.ndarray],
        order: int = DEFAULT_ORDER,
        *,
        trim_cycles: float = DEFAULT_TRIM_CYCLES,
        pad_fraction: float = DEFAULT_PAD_FRACTION,
        remove_row_mean: bool = True,
        detrend: bool = True,
        rate_tolerance: float = DEFAULT_RATE_TOLERANCE,
    ) -> Phaser:
        """Train a Phaser on one or more trials of the same oscillator.

        Args:
            trials: list of (D, T_k) float arrays, one per trial, uniformly sampled in time (the
                same sampling rate in all trials; lengths may differ). Each trial should hold
                at least about 7 cycles.
            order: Fourier order of the protophase corrections (see module docstring).
            trim_cycles: cycles dropped at both ends of each trial from all fits (Hilbert edge
                effects); reduced automatically for short trials.
            pad_fraction: periodic-continuation pad at each end before the Hilbert transform,
                fraction of the record length.
            remove_row_mean: remove each record's own mean after z-scoring, so a record whose
                mean drifted from the training data still winds around the origin.
            detrend: remove each record's one-period local mean before the Hilbert transform,
                so that a transient's slow drift does not leak into later cycles (module
                docstring).
            rate_tolerance: channels whose winding rate differs from the median channel's by
                more than this factor are switched off.

        Returns:
            The trained :class:`Phaser`.

        Raises:
            ValueError: on empty input, inconsistent channel counts, non-finite data, or when no
                channel oscillates.
        """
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
                stacklevel=2,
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
                stacklevel=2,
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
        features = [
            _channel_features(a, u, channel_coefficients, active) for a, u in zip(analytics, units, strict=True)
        ]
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
            _unwrapped_angle(c) + _correction(u, final_coefficients)
            for c, u in zip(combined, combined_units, strict=True)
        ]
        final_offset = _circular_mean(
            np.concatenate([_interp_rows(p[None], c)[0] for p, c in zip(phases_no_offset, crossings, strict=True)])
        )
        return cls(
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

    # ------------------------------------------------------------------------------------------
    # Evaluation.

    def phase(self, x: np.ndarray, *, backend: str = "auto") -> np.ndarray:
        """Phase of one record.

        Args:
            x: (D, T) signal, same channels and sampling rate as the training data.
            backend: see :meth:`phase_batch`.

        Returns:
            (T,) unwrapped phase (rad); 0 mod 2 pi at the Poincare section.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2:
            raise ValueError("x must have shape (D, T)")
        return self.phase_batch(x[None], backend=backend)[0]

    def phase_batch(self, x: np.ndarray, *, chunk_rows: int | None = None, backend: str = "auto") -> np.ndarray:
        """Phase of a batch of records, vectorised over the batch axis.

        Rows are independent: a row holding NaN yields NaN only in that row.

        Args:
            x: (M, D, T) signals, same channels and sampling rate as the training data.
            chunk_rows: rows processed at once (default: chunks of about 4M complex values after
                padding, a few hundred MB of working memory).
            backend: ``"jax"`` (jit-compiled, runs on jax's default device in its default
                precision, float32 unless x64 is enabled; compiles once per chunk shape),
                ``"numpy"`` (float64 on the host), or ``"auto"`` (jax when importable).

        Returns:
            (M, T) unwrapped phase (rad).
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 3 or x.shape[1] != self.num_channels:
            raise ValueError(f"x must have shape (M, {self.num_channels}, T)")
        m, d, n = x.shape
        if n < 2:
            raise ValueError("records need at least 2 samples")
        if m == 0:
            return np.empty((0, n))
        if chunk_rows is None:
            chunk_rows = max(1, _CHUNK_ELEMENTS // (d * (n + 2 * _pad_length(n, self.pad_fraction))))
        evaluate = self._numpy_evaluator() if _resolve_backend(backend) == "numpy" else self._jax_evaluator()
        # Few distinct shapes (jit compiles per shape): a power of two up to chunk_rows rows.
        rows = int(min(chunk_rows, 1 << int(np.ceil(np.log2(m)))))
        out = np.empty((m, n))
        for start in range(0, m, rows):
            block = x[start : start + rows]
            filled = block.shape[0]
            if filled < rows:
                block = np.concatenate([block, np.zeros((rows - filled, d, n))], axis=0)
            out[start : start + filled] = np.asarray(evaluate(block))[:filled]
        return out

    def _params(self) -> dict:
        """Parameters read by :func:`_evaluate`."""
        return {
            "mean": self.mean,
            "scale": self.scale,
            "active": self.active,
            "flip": self.flip,
            "channel_offset": self.channel_offset,
            "channel_coefficients": self.channel_coefficients,
            "projector": self.projector,
            "projector_mean": self.projector_mean,
            "final_coefficients": self.final_coefficients,
            "final_offset": self.final_offset,
            "pad_fraction": self.pad_fraction,
            "remove_row_mean": self.remove_row_mean,
            "detrend": self.detrend,
        }

    def _numpy_evaluator(self):
        params = self._params()
        return lambda block: _evaluate(block, params, np)

    def _jax_evaluator(self):
        # One jitted closure per Phaser (parameters become compile-time constants).
        cached = self.__dict__.get("_jitted")
        if cached is None:
            import jax
            import jax.numpy as jnp

            params = self._params()
            jitted = jax.jit(lambda block: _evaluate(block, params, jnp))
            real_dtype = jnp.zeros(()).dtype  # float32 unless x64 is enabled

            def cached(block: np.ndarray):
                return jitted(jnp.asarray(block, dtype=real_dtype))

            object.__setattr__(self, "_jitted", cached)
        return cached

    # ------------------------------------------------------------------------------------------
    # Persistence.

    def to_dict(self) -> dict[str, np.ndarray]:
        """All parameters as numpy arrays (for ``np.savez``)."""
        return {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, values: dict) -> Phaser:
        """Rebuild a Phaser from :meth:`to_dict` output (or an ``np.load`` of it)."""
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name == "detrend" and f.name not in values:
                continue  # saved before the option existed: its default (False) is what ran
            value = np.asarray(values[f.name])
            if f.name in ("order",):
                kwargs[f.name] = int(value)
            elif f.name in ("final_offset", "pad_fraction", "samples_per_cycle"):
                kwargs[f.name] = float(value)
            elif f.name in ("remove_row_mean", "detrend"):
                kwargs[f.name] = bool(value)
            else:
                kwargs[f.name] = value
        return cls(**kwargs)

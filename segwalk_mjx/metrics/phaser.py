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

Code: the shared arithmetic is in :mod:`.phaser_transforms`, training in :mod:`.phaser_fit`;
this module holds the :class:`Phaser` itself (evaluation and :meth:`Phaser.to_dict` /
:meth:`Phaser.from_dict`); the Phaser files of a results directory are read and written by
:class:`segwalk_mjx.sweep.store.ResultsDir`.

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
from collections.abc import Sequence

import numpy as np

from segwalk_mjx.metrics.phaser_fit import SECTION_HYSTERESIS, fit_parameters  # noqa: F401  (its old home)
from segwalk_mjx.metrics.phaser_transforms import _evaluate, _pad_length

DEFAULT_ORDER = 6
DEFAULT_TRIM_CYCLES = 0.5
DEFAULT_PAD_FRACTION = 0.5
# A channel whose winding rate differs from the median channel's by more than this factor is
# switched off (its Hilbert protophase does not wind once per cycle).
DEFAULT_RATE_TOLERANCE = 1.5
# Complex elements per evaluation chunk (bounds memory of phase_batch to a few hundred MB).
_CHUNK_ELEMENTS = 1 << 22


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
        fields = fit_parameters(
            trials,
            order,
            trim_cycles=trim_cycles,
            pad_fraction=pad_fraction,
            remove_row_mean=remove_row_mean,
            detrend=detrend,
            rate_tolerance=rate_tolerance,
        )
        return cls(**fields)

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

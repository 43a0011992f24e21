"""One saved trial's derived signals as the figures plot them (:class:`TrialView`).

Built from the observation dict of ``timeseries/trial_*.npz`` and the case's Phaser: body frame
and posture (:mod:`segwalk_mjx.metrics.body_frame`), phases, the even/odd difference and its
error from anti-phase (:mod:`segwalk_mjx.metrics.locking`).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping, Sequence

import numpy as np

from segwalk_mjx.metrics.body_frame import body_frame, posture
from segwalk_mjx.metrics.defaults import DEFAULT_TRANSIENT_S
from segwalk_mjx.metrics.locking import even_odd_phase_difference, gait_period, phase_error, segment_signals
from segwalk_mjx.report.stats import nanquantiles


@dataclasses.dataclass
class TrialView:
    """Derived signals of one saved trial, as plotted.

    Attributes:
        trial_id, case_id, n_segments, terrain: identity of the trial.
        time: (T,) s from the trial's start.
        origin: (T, 3) m, body-frame origin O_G (centroid of the segments).
        foot_pos: (T, N, 2, 3) m, foot positions.
        ground_z: (T,) m, mean terrain height under the segments (NaN: no ground).
        height, pitch, roll: (T,) body height (m), pitch and roll (rad) of O_G.
        difference: (T,) rad, even/odd phase difference, or None without a Phaser.
        error: (T,) rad, phase error from anti-phase, or None.
        period: s, gait period (NaN when unknown).
        diverged: whether the trial diverged (its data are frozen after that).
    """

    trial_id: int
    case_id: int
    n_segments: int
    terrain: str
    time: np.ndarray
    origin: np.ndarray
    foot_pos: np.ndarray
    ground_z: np.ndarray
    height: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    difference: np.ndarray | None
    error: np.ndarray | None
    period: float
    diverged: bool

    @property
    def periods(self) -> np.ndarray:
        """(T,) time in gait periods (NaN when the period is unknown)."""
        if not np.isfinite(self.period) or self.period <= 0:
            return np.full_like(self.time, np.nan)
        return self.time / self.period


def trial_phases(ts: Mapping, phaser) -> np.ndarray:
    """(N, T) segment phases of one saved trial from a Phaser (numpy backend, float64)."""
    signals = segment_signals(ts)  # (N, 7, T)
    if not np.all(np.isfinite(signals)):
        signals = np.where(np.isfinite(signals), signals, 0.0)
    return phaser.phase_batch(signals, backend="numpy")


def trial_view(
    ts: Mapping, phaser=None, period: float | None = None, transient_s: float = DEFAULT_TRANSIENT_S
) -> TrialView:
    """Derived signals of one saved trial (the observation dict of ``timeseries/trial_*.npz``).

    Args:
        ts: observation dict of one trial (``time`` (T,), ``seg_pos`` (T, N, 3), ...), with the
            scalar identity fields ``trial_id``, ``case_id``, ``terrain`` where available.
        phaser: Phaser of the trial's case, or None (no phase signals).
        period: gait period (s); None or NaN: estimated from the phases after ``transient_s``.
        transient_s: initial time (s) left out of the period estimate.
    """
    time = np.asarray(ts["time"], dtype=np.float64)
    seg_pos = np.asarray(ts["seg_pos"], dtype=np.float64)
    seg_zaxis = np.asarray(ts["seg_zaxis"], dtype=np.float64)
    ground_z = np.broadcast_to(np.asarray(ts.get("ground_z", np.nan), dtype=np.float64), time.shape)
    origin, _, _, _ = body_frame(seg_pos, seg_zaxis)
    pose = posture(seg_pos, seg_zaxis, ground_z)
    difference = error = None
    per = math.nan if period is None else float(period)
    if phaser is not None:
        phases = trial_phases(ts, phaser)
        difference = even_odd_phase_difference(phases)
        error = phase_error(difference)
        if not np.isfinite(per):
            steady = time >= transient_s
            if steady.sum() < 2:
                steady = np.ones_like(time, dtype=bool)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                per = float(np.nanmedian(gait_period(phases[:, steady], time[steady])))
    flag = np.asarray(ts.get("diverged_series", ts.get("diverged", False)), dtype=bool)
    return TrialView(
        trial_id=int(np.asarray(ts.get("trial_id", -1))),
        case_id=int(np.asarray(ts.get("case_id", -1))),
        n_segments=int(seg_pos.shape[-2]),
        terrain=str(np.asarray(ts.get("terrain", "?"))),
        time=time,
        origin=origin,
        foot_pos=np.asarray(ts["foot_pos"], dtype=np.float64),
        ground_z=np.array(ground_z),
        height=pose["height"],
        pitch=pose["pitch"],
        roll=pose["roll"],
        difference=difference,
        error=error,
        period=per,
        diverged=bool(flag.any()),
    )


def error_band(
    views: Sequence[TrialView], grid: np.ndarray | None = None, quantiles: Sequence[float] = (0.1, 0.5, 0.9)
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quantiles of the phase error across trials on a common time-in-periods grid.

    Each trial's error is interpolated linearly onto ``grid`` (periods) inside its own record
    and NaN outside it.

    Returns:
        grid (G,), quantiles (len(quantiles), G), count (G,) of trials covering each point.
    """
    usable = [v for v in views if v.error is not None and np.isfinite(v.period) and v.period > 0]
    if grid is None:
        end = max((float(v.periods[-1]) for v in usable), default=0.0)
        grid = np.linspace(0.0, end, max(2, int(math.ceil(end * 25)) + 1))
    stack = np.full((len(usable), grid.size), np.nan)
    for i, v in enumerate(usable):
        x, y = v.periods, v.error
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.sum() < 2:
            continue
        inside = (grid >= x[ok][0]) & (grid <= x[ok][-1])
        stack[i, inside] = np.interp(grid[inside], x[ok], y[ok])
    count = np.isfinite(stack).sum(axis=0)
    if len(usable) == 0:
        return grid, np.full((len(quantiles), grid.size), np.nan), count
    return grid, nanquantiles(stack, quantiles, axis=0), count

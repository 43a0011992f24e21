"""Statistics of a trials table behind the figures and the report's tables.

Success, its Wilson interval, bootstrap intervals of medians, the (terrain, robot length)
groups of a table in display order, and the binning of a varied controller parameter. Plain
numpy and pandas; no plotting.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence

import numpy as np

from segwalk_mjx.terrain.kinds import TERRAIN_NAMES

TERRAIN_ORDER = TERRAIN_NAMES  # display order of terrains: the order of their codes
Z_95 = 1.959963984540054  # two-sided 95% normal quantile


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion.

    Args:
        successes: number of successes k (0 <= k <= n).
        trials: number of trials n.
        z: normal quantile (1.96 for 95%).

    Returns:
        (low, high) in [0, 1]; (nan, nan) when ``trials == 0``.
    """
    n = int(trials)
    if n <= 0:
        return (math.nan, math.nan)
    k = min(max(int(successes), 0), n)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / denom
    low = 0.0 if k == 0 else max(0.0, centre - half)
    high = 1.0 if k == n else min(1.0, centre + half)
    return (low, high)


BOOTSTRAP_MAX_SAMPLES = 2000  # larger samples use the order-statistic interval (same answer, no resampling cost)


def bootstrap_median_ci(
    values: Iterable[float], n_boot: int = 1000, level: float = 0.95, seed: int = 0
) -> tuple[float, float, float]:
    """Median and percentile-bootstrap confidence interval of the median.

    Non-finite values are dropped. Samples larger than :data:`BOOTSTRAP_MAX_SAMPLES` use the
    distribution-free order-statistic interval (ranks ``n/2 -+ z sqrt(n)/2``), to which the
    bootstrap interval converges, so large sweeps are not resampled.

    Returns:
        (median, low, high); all NaN for no finite value; low = high = median for one value.
    """
    x = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    if x.size == 0:
        return (math.nan, math.nan, math.nan)
    med = float(np.median(x))
    if x.size == 1:
        return (med, med, med)
    if x.size > BOOTSTRAP_MAX_SAMPLES:
        from statistics import NormalDist

        z = NormalDist().inv_cdf(0.5 + level / 2.0)
        xs = np.sort(x)
        half = z * math.sqrt(x.size) / 2.0
        lo = int(max(0, math.floor(x.size / 2.0 - half)))
        hi = int(min(x.size - 1, math.ceil(x.size / 2.0 + half)))
        return (med, float(xs[lo]), float(xs[hi]))
    rng = np.random.default_rng(seed)
    boots = np.median(rng.choice(x, size=(n_boot, x.size), replace=True), axis=1)
    alpha = (1.0 - level) / 2.0
    low, high = np.quantile(boots, [alpha, 1.0 - alpha])
    return (med, float(low), float(high))


def nanquantiles(stack: np.ndarray, qs: Sequence[float], axis: int = 0) -> np.ndarray:
    """``np.nanquantile`` without the all-NaN warning (all-NaN slices give NaN)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanquantile(stack, qs, axis=axis)


def success_mask(df) -> np.ndarray:
    """Per-row success: phase-locked, did not fall, did not diverge, crossed the terrain's feature."""
    if len(df) == 0:
        return np.zeros(0, dtype=bool)
    locked = np.isfinite(df["lock_time_periods"].to_numpy(dtype=np.float64))
    fell = df["fell"].to_numpy(dtype=bool) if "fell" in df else np.zeros(len(df), bool)
    div = df["diverged"].to_numpy(dtype=bool) if "diverged" in df else np.zeros(len(df), bool)
    crossed = df["traversed"].to_numpy(dtype=bool) if "traversed" in df else np.ones(len(df), bool)
    return locked & ~fell & ~div & crossed


def ordered_terrains(names: Iterable[str]) -> list[str]:
    """Distinct terrain names, in :data:`TERRAIN_ORDER` first, unknown ones after (sorted)."""
    present = set(str(n) for n in names)
    known = [t for t in TERRAIN_ORDER if t in present]
    return known + sorted(present - set(known))


def _groups(df) -> list[tuple[str, int]]:
    """(terrain, n_segments) groups present, terrains in order, then segment counts."""
    if len(df) == 0:
        return []
    out = []
    for terrain in ordered_terrains(df["terrain"].unique()):
        for n in sorted(int(x) for x in df.loc[df["terrain"] == terrain, "n_segments"].unique()):
            out.append((terrain, n))
    return out


DISCRETE_MAX_VALUES = 12  # a parameter with at most this many distinct values is treated as a grid axis
CONTINUOUS_BINS = 8


def parameter_bins(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bin index per value and bin centres: distinct values for a grid axis (few values),
    quantile bins for a continuous (uniformly drawn) parameter."""
    values = np.asarray(values, dtype=np.float64)
    distinct = np.unique(values[np.isfinite(values)])
    if distinct.size <= DISCRETE_MAX_VALUES:
        index = np.searchsorted(distinct, values)
        return np.where(np.isfinite(values), index, -1), distinct
    edges = np.unique(np.quantile(values[np.isfinite(values)], np.linspace(0, 1, CONTINUOUS_BINS + 1)))
    index = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, edges.size - 2)
    centres = np.array([np.median(values[index == b]) if np.any(index == b) else np.nan for b in range(edges.size - 1)])
    return np.where(np.isfinite(values), index, -1), centres


def parameter_trend(df, parameter: str, column: str, seed: int = 0) -> list[dict]:
    """Per parameter bin of one (terrain, n_segments) table: median and bootstrap 95% CI of
    ``column`` over the bin's non-diverged trials, or, for ``column == 'success'``, the success
    rate over all of the bin's trials and its Wilson interval. Bins come from all rows
    (:func:`parameter_bins`), so every column shares them.

    Returns:
        one dict per non-empty bin: ``value`` (bin centre), ``n`` (trials in the bin),
        ``finite`` (trials with a finite value), ``stat``, ``low``, ``high``.
    """
    if len(df) == 0:
        return []
    index, centres = parameter_bins(df[parameter].to_numpy(dtype=np.float64))
    ok = success_mask(df)
    alive = ~df["diverged"].to_numpy(dtype=bool)
    values = None if column == "success" else df[column].to_numpy(dtype=np.float64)
    rows = []
    for b, centre in enumerate(centres):
        sel = index == b
        n = int(sel.sum())
        if not n:
            continue
        if values is None:
            k = int(ok[sel].sum())
            low, high = wilson_interval(k, n)
            rows.append({"value": float(centre), "n": n, "finite": n, "stat": k / n, "low": low, "high": high})
        else:
            x = values[sel & alive]
            med, low, high = bootstrap_median_ci(x, seed=seed)
            rows.append(
                {
                    "value": float(centre),
                    "n": n,
                    "finite": int(np.isfinite(x).sum()),
                    "stat": med,
                    "low": low,
                    "high": high,
                }
            )
    return rows

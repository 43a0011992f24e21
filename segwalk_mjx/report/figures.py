"""Figures of a sweep's results (the paper's Figs. "Robustness of Phase Convergence" and
"combined_plots_3seg/8seg", plus distributions, success rates and parameter trends).

Every plotting function builds a :class:`matplotlib.figure.Figure` directly (no pyplot, no
global state, any backend) and returns it; :func:`save_figure` writes it as PNG and PDF. The
functions take plain data: a trials table (``pandas.DataFrame`` with the columns of
``trials.parquet``) or :class:`TrialView` objects computed from saved time series with
:func:`trial_view`. Loading a results directory and choosing trials is ``report.py``'s job.

Conventions: terrains are ordered and coloured as in :data:`TERRAIN_ORDER` /
:data:`TERRAIN_COLORS` (flat blue solid, rough red dashed, as in the paper); time in gait
periods is ``t / period`` with ``t`` counted from the trial's start; the phase error is
``|wrap(even/odd difference - pi)|`` (rad); a trial *succeeds* when it phase-locked
(finite ``lock_time_periods``), did not fall and did not diverge.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from segwalk_mjx.metrics.body_frame import body_frame, posture
from segwalk_mjx.metrics.gait import (
    DEFAULT_LOCK_THRESHOLD_RAD,
    even_odd_phase_difference,
    gait_period,
    phase_error,
    segment_signals,
)

TERRAIN_ORDER = ("floating", "flat", "rough", "hill", "stairs")
TERRAIN_COLORS = {
    "floating": "tab:gray",
    "flat": "tab:blue",
    "rough": "tab:red",
    "hill": "tab:green",
    "stairs": "tab:purple",
}
TERRAIN_STYLES = {"floating": ":", "flat": "-", "rough": "--", "hill": "-.", "stairs": (0, (5, 1, 1, 1))}
SEGMENT_MARKERS = ("o", "s", "^", "D", "v", "P", "X")
Z_95 = 1.959963984540054  # two-sided 95% normal quantile


# ----------------------------------------------------------------------------------------------
# Statistics used by the figures and the report tables.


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


# ----------------------------------------------------------------------------------------------
# One trial's derived signals.


@dataclasses.dataclass
class TrialView:
    """Derived signals of one saved trial, as plotted.

    Attributes:
        trial_id, case_id, n_segments, terrain: identity of the trial.
        time: (T,) s from the trial's start.
        origin: (T, 3) m, body-frame origin O_G (centroid of the segments).
        foot_pos: (T, N, 2, 3) m, foot positions.
        ground_z: (T,) m, terrain height under the centroid (NaN: no ground).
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


def trial_view(ts: Mapping, phaser=None, period: float | None = None, transient_s: float = 2.0) -> TrialView:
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


# ----------------------------------------------------------------------------------------------
# Saving.


def save_figure(fig: Figure, directory: str | Path, stem: str, dpi: int = 150) -> list[Path]:
    """Write ``fig`` as ``directory/stem.png`` and ``directory/stem.pdf``; returns both paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "pdf"):
        path = directory / f"{stem}.{ext}"
        fig.savefig(path, dpi=dpi, bbox_inches="tight")
        paths.append(path)
    return paths


def break_wraps(x: np.ndarray, y: np.ndarray, span: float = 2 * math.pi) -> tuple[np.ndarray, np.ndarray]:
    """Insert NaN between samples where a wrapped angle jumps by more than half ``span``, so
    a line plot shows no vertical wrap-around strokes."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    jumps = np.flatnonzero(np.abs(np.diff(y)) > span / 2) + 1
    if jumps.size == 0:
        return x, y
    return np.insert(x, jumps, np.nan), np.insert(y, jumps, np.nan)


def _empty_note(ax, text: str):
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9, color="0.4", wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _message_figure(text: str, size=(6.0, 2.0)) -> Figure:
    fig = Figure(figsize=size, layout="constrained")
    _empty_note(fig.add_subplot(1, 1, 1), text)
    return fig


# ----------------------------------------------------------------------------------------------
# Figure 1: synchronisation.


def synchronisation_figure(
    views_by_segments: Mapping[int, Mapping[str, Sequence[TrialView]]],
    lock_threshold_rad: float = DEFAULT_LOCK_THRESHOLD_RAD,
    max_traces: int = 60,
) -> Figure:
    """Phase error against time in gait periods from random initial phases.

    One panel per segment count; per terrain the thin individual traces (at most
    ``max_traces`` drawn), the median and the 10-90% band over all traces (paper: flat blue
    solid, rough red dashed).

    Args:
        views_by_segments: ``{n_segments: {terrain: [TrialView, ...]}}`` with phases.
        lock_threshold_rad: drawn as a dotted line.
        max_traces: individual traces drawn per terrain and panel.
    """
    counts = sorted(views_by_segments)
    if not counts:
        return _message_figure("no trial with a saved time series and a phase estimate")
    fig = Figure(figsize=(5.0 * len(counts), 3.6), layout="constrained")
    axes = fig.subplots(1, len(counts), squeeze=False, sharey=True)[0]
    for ax, n in zip(axes, counts, strict=True):
        drawn = False
        for terrain in ordered_terrains(views_by_segments[n]):
            views = [v for v in views_by_segments[n][terrain] if v.error is not None and np.isfinite(v.period)]
            color = TERRAIN_COLORS.get(terrain, "k")
            style = TERRAIN_STYLES.get(terrain, "-")
            if not views:
                ax.plot([], [], color=color, ls=style, lw=2.0, alpha=0.4, label=f"{terrain}: no usable trial")
                continue
            for v in views[:max_traces]:
                ax.plot(v.periods, v.error, color=color, lw=0.5, alpha=0.35, ls="-")
            grid, (q10, q50, q90), count = error_band(views)
            ok = count > 0
            ax.fill_between(grid[ok], q10[ok], q90[ok], color=color, alpha=0.18, lw=0)
            ax.plot(grid[ok], q50[ok], color=color, ls=style, lw=2.0, label=f"{terrain} (median, n={len(views)})")
            drawn = True
        ax.axhline(lock_threshold_rad, color="k", ls=":", lw=0.8)
        ax.set_xlabel("time (gait periods)")
        ax.set_title(f"{n} segments ({2 * n} legs)")
        ax.set_ylim(0.0, math.pi)
        ax.grid(alpha=0.3)
        if drawn:
            ax.set_xlim(left=0.0)
        else:
            ax.set_xlim(0.0, 1.0)
            ax.text(0.5, 0.5, "no usable trace", ha="center", va="center", transform=ax.transAxes, color="0.4")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="upper right")
    axes[0].set_ylabel("phase error |diff - pi| (rad)")
    fig.suptitle("Robustness of phase convergence: 10-90% band, median, individual trials", fontsize=10)
    return fig


# ----------------------------------------------------------------------------------------------
# Figure 2: terrain robustness panels.

TERRAIN_PANEL_ROWS = (
    "side view x-z (m)",
    "top view x-y (m)",
    "even/odd phase difference (rad)",
    "body height (m)",
    "pitch (rad)",
    "roll (rad)",
)


def terrain_panels_figure(
    n_segments: int, views: Mapping[str, TrialView | None], notes: Mapping[str, str] | None = None
) -> Figure:
    """The paper's combined plot for one robot length: one column per terrain.

    Rows: side view (x-z) and top view (x-y) of the body origin (black) and the feet (left
    legs blue, right legs orange, thin), the even/odd phase difference over time (pi dashed),
    body height, pitch and roll over time. Posture rows are left empty for floating, where they
    are not defined (no ground), as in the paper.

    Args:
        n_segments: robot length (for the title).
        views: ``{terrain: TrialView or None}`` (None: no usable trial; ``notes`` says why).
        notes: optional text per terrain shown in the column title / empty panels.
    """
    notes = dict(notes or {})
    terrains = ordered_terrains(views)
    if not terrains:
        return _message_figure(f"{n_segments} segments: no terrain with a saved time series")
    ncol = len(terrains)
    fig = Figure(figsize=(3.3 * ncol + 0.6, 13.0), layout="constrained")
    axes = fig.subplots(len(TERRAIN_PANEL_ROWS), ncol, squeeze=False)
    for j, terrain in enumerate(terrains):
        v = views[terrain]
        col = axes[:, j]
        letter = chr(ord("a") + j)
        title = f"({letter}) {terrain}"
        if v is not None:
            title += f"\ntrial {v.trial_id}"
        col[0].set_title(title, fontsize=10)
        if v is None:
            for ax in col:
                _empty_note(ax, notes.get(terrain, "no usable trial"))
            continue
        t = v.time
        # Trajectories.
        for side, color in ((0, "tab:blue"), (1, "tab:orange")):
            for k in range(v.foot_pos.shape[1]):
                feet = v.foot_pos[:, k, side]
                col[0].plot(feet[:, 0], feet[:, 2], color=color, lw=0.4, alpha=0.6)
                col[1].plot(feet[:, 0], feet[:, 1], color=color, lw=0.4, alpha=0.6)
        col[0].plot(v.origin[:, 0], v.origin[:, 2], color="k", lw=1.4, label="body O_G")
        if np.isfinite(v.ground_z).any():
            col[0].plot(v.origin[:, 0], v.ground_z, color="0.5", lw=0.8, ls="--", label="ground under O_G")
        col[1].plot(v.origin[:, 0], v.origin[:, 1], color="k", lw=1.4)
        col[1].set_aspect("equal", adjustable="datalim")
        col[0].set_xlabel("x (m)", fontsize=8)
        col[1].set_xlabel("x (m)", fontsize=8)
        if j == 0:
            col[0].legend(fontsize=7, loc="best")
        # Phase difference, wrapped to [0, 2 pi) so that anti-phase (pi) sits mid-axis.
        if v.difference is not None:
            col[2].plot(
                *break_wraps(t, np.mod(v.difference, 2 * math.pi)), color=TERRAIN_COLORS.get(terrain, "k"), lw=0.9
            )
            col[2].axhline(math.pi, color="k", ls="--", lw=0.8)
            col[2].set_ylim(0.0, 2 * math.pi)
            col[2].set_yticks([0, math.pi / 2, math.pi, 3 * math.pi / 2, 2 * math.pi])
            col[2].set_yticklabels(["0", "pi/2", "pi", "3pi/2", "2pi"])
        else:
            _empty_note(col[2], "no phase estimate (Phaser unavailable)")
        # Posture.
        if terrain == "floating" or not np.isfinite(v.height).any():
            for ax in col[3:]:
                _empty_note(ax, "posture not defined\n(floating: no ground)")
        else:
            col[3].plot(t, v.height, color="k", lw=0.9)
            col[4].plot(t, v.pitch, color="tab:green", lw=0.9)
            col[5].plot(*break_wraps(t, v.roll), color="tab:brown", lw=0.9)
            for ax in col[4:]:
                ax.axhline(0.0, color="0.6", lw=0.6)
        for ax in col[2:]:
            ax.set_xlabel("time (s)", fontsize=8)
        for ax in col:
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
    for i, label in enumerate(TERRAIN_PANEL_ROWS):
        axes[i, 0].set_ylabel(label, fontsize=8)
    fig.suptitle(
        f"{n_segments}-segment robot: body (black) and foot (blue left, orange right) trajectories, "
        "phase difference and posture",
        fontsize=10,
    )
    return fig


# ----------------------------------------------------------------------------------------------
# Figure 3: distributions, success rates, parameter trends.


def _groups(df) -> list[tuple[str, int]]:
    """(terrain, n_segments) groups present, terrains in order, then segment counts."""
    if len(df) == 0:
        return []
    out = []
    for terrain in ordered_terrains(df["terrain"].unique()):
        for n in sorted(int(x) for x in df.loc[df["terrain"] == terrain, "n_segments"].unique()):
            out.append((terrain, n))
    return out


def _group_positions(groups: list[tuple[str, int]], counts: list[int]) -> tuple[np.ndarray, list[str], np.ndarray]:
    """x positions of the groups: terrains at integers, segment counts offset within."""
    terrains = ordered_terrains(t for t, _ in groups)
    width = 0.8 / max(1, len(counts))
    pos = []
    for terrain, n in groups:
        k = counts.index(n)
        pos.append(terrains.index(terrain) + (k - (len(counts) - 1) / 2) * width)
    return np.asarray(pos), terrains, np.arange(len(terrains))


def _segment_color(counts: list[int], n: int):
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    if len(counts) == 1:
        return cmap(0.35)
    return cmap(0.1 + 0.75 * counts.index(n) / (len(counts) - 1))


def distributions_figure(df, seed: int = 0) -> Figure:
    """Box plots (with jittered points) of lock time (locked trials) and steady-state phase
    error per terrain and robot length. Under each box: locked / total."""
    groups = _groups(df)
    if not groups:
        return _message_figure("no trials")
    counts = sorted({n for _, n in groups})
    pos, terrains, ticks = _group_positions(groups, counts)
    width = 0.8 / max(1, len(counts)) * 0.8
    rng = np.random.default_rng(seed)
    fig = Figure(figsize=(max(6.0, 1.6 * len(terrains) * max(1, len(counts)) + 2.0), 4.0), layout="constrained")
    axes = fig.subplots(1, 2)
    specs = (
        ("lock_time_periods", "lock time (gait periods)", axes[0]),
        ("steady_error_mean_rad", "steady-state phase error (rad)", axes[1]),
    )
    for column, label, ax in specs:
        for (terrain, n), x in zip(groups, pos, strict=True):
            sel = (df["terrain"] == terrain) & (df["n_segments"] == n) & ~df["diverged"].astype(bool)
            values = df.loc[sel, column].to_numpy(dtype=np.float64)
            total = int(((df["terrain"] == terrain) & (df["n_segments"] == n)).sum())
            finite = values[np.isfinite(values)]
            color = _segment_color(counts, n)
            if finite.size:
                bp = ax.boxplot(
                    [finite], positions=[x], widths=width, showfliers=False, patch_artist=True, manage_ticks=False
                )
                for patch in bp["boxes"]:
                    patch.set_facecolor(color)
                    patch.set_alpha(0.45)
                for med in bp["medians"]:
                    med.set_color("k")
                jitter = rng.uniform(-width / 3, width / 3, finite.size)
                ax.scatter(x + jitter, finite, s=6, color=color, alpha=0.7, edgecolors="none", zorder=3)
            what = "locked" if column == "lock_time_periods" else "finite"
            ax.annotate(
                f"{finite.size}/{total}\n{what}",
                (x, 0.0),
                xycoords=("data", "axes fraction"),
                xytext=(0, 2),
                textcoords="offset points",
                ha="center",
                va="bottom",
                fontsize=6,
                color="0.3",
            )
        ax.set_xticks(ticks)
        ax.set_xticklabels(terrains)
        ax.set_xlim(-0.6, len(terrains) - 0.4)
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3, axis="y")
    handles = [axes[0].scatter([], [], color=_segment_color(counts, n), label=f"{n} segments", s=20) for n in counts]
    axes[1].legend(handles=handles, fontsize=8, loc="upper left")
    fig.suptitle("Distributions over all trials (diverged trials excluded)", fontsize=10)
    return fig


def success_figure(df) -> Figure:
    """Success rate (locked, not fell, not diverged) per terrain and robot length, with 95%
    Wilson intervals; also drawn: the share of trials that did not fall and did not diverge
    (hollow markers)."""
    groups = _groups(df)
    if not groups:
        return _message_figure("no trials")
    counts = sorted({n for _, n in groups})
    pos, terrains, ticks = _group_positions(groups, counts)
    width = 0.8 / max(1, len(counts)) * 0.8
    ok = success_mask(df)
    upright = ~df["fell"].to_numpy(bool) & ~df["diverged"].to_numpy(bool)
    fig = Figure(figsize=(max(5.0, 1.3 * len(terrains) * max(1, len(counts)) + 2.0), 3.6), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    for (terrain, n), x in zip(groups, pos, strict=True):
        sel = ((df["terrain"] == terrain) & (df["n_segments"] == n)).to_numpy()
        total = int(sel.sum())
        k = int(ok[sel].sum())
        rate = k / total if total else math.nan
        low, high = wilson_interval(k, total)
        color = _segment_color(counts, n)
        ax.bar(x, rate, width=width, color=color, alpha=0.6)
        if total:
            ax.errorbar(x, rate, yerr=[[max(0.0, rate - low)], [max(0.0, high - rate)]], color="k", capsize=3, lw=1)
        ax.scatter(
            [x],
            [upright[sel].mean() if total else np.nan],
            marker="o",
            facecolors="none",
            edgecolors="k",
            s=18,
            zorder=4,
        )
        ax.text(x, min(1.0, high) + 0.02, f"{k}/{total}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(ticks)
    ax.set_xticklabels(terrains)
    ax.set_xlim(-0.6, len(terrains) - 0.4)
    ax.set_ylim(0.0, 1.15)
    ax.set_ylabel("success rate (locked, upright, finite)")
    ax.grid(alpha=0.3, axis="y")
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Patch(color=_segment_color(counts, n), alpha=0.6, label=f"{n} segments") for n in counts]
    handles.append(
        Line2D(
            [], [], marker="o", ls="none", markerfacecolor="none", markeredgecolor="k", label="did not fall / diverge"
        )
    )
    ax.legend(handles=handles, fontsize=7, loc="upper right", ncol=len(handles))
    fig.suptitle("Success rate with 95% Wilson intervals", fontsize=10)
    return fig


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


PARAMETER_ROWS = (
    ("success", "success rate"),
    ("lock_time_periods", "lock time (periods)\nlocked trials"),
    ("speed_mps", "speed (m/s)"),
)


def parameter_figure(df, parameters: Sequence[str], seed: int = 0) -> Figure:
    """Success rate, lock time and speed against each varied controller parameter.

    One column per parameter; per (terrain, n_segments) a line of medians over the trials at
    each parameter value (marginal over the other varied parameters) with a bootstrap 95% band
    (Wilson interval for the success rate). Continuous parameters are binned by quantiles.
    """
    parameters = list(parameters)
    if not parameters or len(df) == 0:
        return _message_figure("no controller parameter varies in this sweep")
    groups = _groups(df)
    counts = sorted({n for _, n in groups})
    fig = Figure(figsize=(3.2 * len(parameters) + 0.8, 8.0), layout="constrained")
    axes = fig.subplots(len(PARAMETER_ROWS), len(parameters), squeeze=False, sharex="col")
    for j, parameter in enumerate(parameters):
        for terrain, n in groups:
            sub = df[(df["terrain"] == terrain) & (df["n_segments"] == n)]
            color = TERRAIN_COLORS.get(terrain, "k")
            marker = SEGMENT_MARKERS[counts.index(n) % len(SEGMENT_MARKERS)]
            label = f"{terrain}, {n} seg"
            for i, (column, _) in enumerate(PARAMETER_ROWS):
                rows = parameter_trend(sub, parameter, column, seed=seed)
                if not rows:
                    continue
                x = np.array([r["value"] for r in rows])
                y = np.array([r["stat"] for r in rows])
                lo = np.array([r["low"] for r in rows])
                hi = np.array([r["high"] for r in rows])
                ax = axes[i, j]
                ax.fill_between(x, lo, hi, color=color, alpha=0.15, lw=0)
                ax.plot(
                    x, y, color=color, ls=TERRAIN_STYLES.get(terrain, "-"), marker=marker, ms=4, lw=1.2, label=label
                )
        for i, (_, ylabel) in enumerate(PARAMETER_ROWS):
            ax = axes[i, j]
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
            if j == 0:
                ax.set_ylabel(ylabel, fontsize=8)
        axes[0, j].set_ylim(-0.05, 1.05)
        axes[-1, j].set_xlabel(parameter, fontsize=9)
    if axes[0, 0].get_legend_handles_labels()[0]:
        axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle("Controller parameters: medians with bootstrap 95% bands (success: Wilson)", fontsize=10)
    return fig

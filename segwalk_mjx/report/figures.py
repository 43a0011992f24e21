"""Figures of a sweep's results (the paper's Figs. "Robustness of Phase Convergence" and
"combined_plots_3seg/8seg", plus distributions, success rates and parameter trends).

Every plotting function builds a :class:`matplotlib.figure.Figure` directly (no pyplot, no
global state, any backend) and returns it; :func:`save_figure` writes it as PNG and PDF. The
functions take plain data: a trials table (``pandas.DataFrame`` with the columns of
``trials.parquet``) or :class:`TrialView` objects computed from saved time series with
:func:`trial_view`. Loading a results directory is :mod:`.results`' job, choosing trials
:mod:`.cases`'; the statistics the figures draw are in :mod:`.stats` (all importable from here).

Conventions: terrains are ordered and coloured as in :data:`TERRAIN_ORDER` /
:data:`TERRAIN_COLORS` (flat blue solid, rough red dashed, as in the paper); time in gait
periods is ``t / period`` with ``t`` counted from the trial's start; the phase error is
``|wrap(even/odd difference - pi)|`` (rad); a trial *succeeds* when it phase-locked
(finite ``lock_time_periods``), did not fall and did not diverge.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from segwalk_mjx.metrics.defaults import DEFAULT_LOCK_THRESHOLD_RAD
from segwalk_mjx.report.stats import (  # noqa: F401  (re-exported: their old home)
    BOOTSTRAP_MAX_SAMPLES,
    CONTINUOUS_BINS,
    DISCRETE_MAX_VALUES,
    TERRAIN_ORDER,
    Z_95,
    _groups,
    bootstrap_median_ci,
    nanquantiles,
    ordered_terrains,
    parameter_bins,
    parameter_trend,
    success_mask,
    wilson_interval,
)
from segwalk_mjx.report.trial_view import TrialView, error_band, trial_phases, trial_view  # noqa: F401

TERRAIN_COLORS = {
    "floating": "tab:gray",
    "flat": "tab:blue",
    "rough": "tab:red",
    "hill": "tab:green",
    "stairs": "tab:purple",
}
TERRAIN_STYLES = {"floating": ":", "flat": "-", "rough": "--", "hill": "-.", "stairs": (0, (5, 1, 1, 1))}
SEGMENT_MARKERS = ("o", "s", "^", "D", "v", "P", "X")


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
            col[0].plot(v.origin[:, 0], v.ground_z, color="0.5", lw=0.8, ls="--", label="ground under the segments")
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
    """Success rate (locked, not fell, not diverged, traversed) per terrain and robot length, with
    95% Wilson intervals; also drawn: the share of trials that did not fall and did not diverge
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
        standing = upright[sel].mean() if total else np.nan
        ax.scatter(
            [x],
            [standing],
            marker="o",
            facecolors="none",
            edgecolors="k",
            s=18,
            zorder=4,
        )
        top = min(1.0, np.nanmax([high, standing]))  # above the hollow marker too
        ax.text(x, top + 0.02, f"{k}/{total}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(ticks)
    ax.set_xticklabels(terrains)
    ax.set_xlim(-0.6, len(terrains) - 0.4)
    ax.set_ylim(0.0, 1.15)
    ax.set_ylabel("success rate (locked, upright, finite, traversed)")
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

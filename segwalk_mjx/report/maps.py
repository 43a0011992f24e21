"""Maps no paper has (issue 13): robot length, terrain difficulty and parameter-pair maps.

Sections 3d-3f of ``report.md`` and their figures, drawn from any sweep that varies the
relevant things; a section whose axis does not vary says so in one sentence and writes no
figure.

* 3d (:func:`robot_length_section`): success, lock time and speed against the number of legs
  (2 x ``n_segments``), one line per terrain, pooling every trial of a (robot length, terrain).
* 3e (:func:`difficulty_section`): success against each varied terrain-shape parameter on the
  terrain it shapes (:data:`DIFFICULTY_PARAMETERS`), one line per robot length, and where each
  robot length stops walking (:func:`break_point`).
* 3f (:func:`maps_section`): heat maps of success and of the median lock time over pairs of
  varied controller / physical parameters, per (terrain, robot length).

Success is :func:`.stats.success_mask`; rates carry Wilson 95% intervals, medians bootstrap 95%
intervals; lock times and speeds leave diverged trials out, as elsewhere in the report.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from segwalk_mjx.report.cases import _param_defaults, varied_parameters
from segwalk_mjx.report.figures import SEGMENT_MARKERS, TERRAIN_COLORS, TERRAIN_STYLES, _segment_color, save_figure
from segwalk_mjx.report.stats import (
    _groups,
    bootstrap_median_ci,
    ordered_terrains,
    parameter_bins,
    success_mask,
    wilson_interval,
)
from segwalk_mjx.report.tables import _figure_md, _fmt, _md_table

# Terrain-shape parameter: (the terrain it shapes, +1 when larger values are harder, -1 when smaller are).
DIFFICULTY_PARAMETERS = {
    "rough_z_scale": ("rough", 1),
    "rough_corr_length": ("rough", -1),  # a shorter correlation length makes the ground more jagged
    "hill_slope_deg": ("hill", 1),
    "stair_riser": ("stairs", 1),
}
BREAK_RATE = 0.5  # a robot length "stops walking" where its success rate falls below this
MAX_MAP_PAIRS = 6
MAX_MAP_GROUPS = 10  # (terrain, robot length) panels per map row
MIN_CELL_TRIALS = 5  # map cells with fewer trials are hatched and not coloured


def _alive(df: pd.DataFrame) -> np.ndarray:
    return ~df["diverged"].to_numpy(dtype=bool)


def _rate_stats(ok: np.ndarray) -> dict:
    """Success count, rate and Wilson 95% interval of a boolean array of trials."""
    n, k = int(ok.size), int(ok.sum())
    low, high = wilson_interval(k, n)
    return {"n": n, "success": k, "rate": k / n if n else math.nan, "low": low, "high": high}


# ----------------------------------------------------------------------------------------------
# 3d. Robot length.


def robot_length_rows(df: pd.DataFrame, seed: int = 0) -> list[dict]:
    """One dict per (terrain, n_segments), terrains in display order then segment counts:
    ``terrain``, ``n_segments``, ``legs`` (2 n), ``n``, ``success``, ``rate``, ``low``, ``high``
    (Wilson), ``locked``, ``lock`` / ``lock_low`` / ``lock_high`` (median lock time in gait
    periods of locked, non-diverged trials, bootstrap 95%), ``speed`` / ``speed_low`` /
    ``speed_high`` (median speed in m/s of non-diverged trials). Every trial of the group is pooled."""
    ok = success_mask(df)
    rows = []
    for terrain, n in _groups(df):
        sel = ((df["terrain"] == terrain) & (df["n_segments"] == n)).to_numpy()
        sub = df[sel]
        alive = _alive(sub)
        lock = sub["lock_time_periods"].to_numpy(np.float64)[alive]
        speed = sub["speed_mps"].to_numpy(np.float64)[alive]
        row = {"terrain": terrain, "n_segments": int(n), "legs": 2 * int(n), **_rate_stats(ok[sel])}
        row["locked"] = int(np.isfinite(lock).sum())
        row["lock"], row["lock_low"], row["lock_high"] = bootstrap_median_ci(lock, seed=seed)
        row["speed"], row["speed_low"], row["speed_high"] = bootstrap_median_ci(speed, seed=seed)
        rows.append(row)
    return rows


ROBOT_LENGTH_PANELS = (
    ("rate", "low", "high", "success rate"),
    ("lock", "lock_low", "lock_high", "median lock time (periods)\nlocked trials"),
    ("speed", "speed_low", "speed_high", "median speed (m/s)"),
)


def robot_length_figure(rows: Sequence[dict]) -> Figure:
    """Three panels against the number of legs: success rate (Wilson band), median lock time and
    median speed (bootstrap bands); one line per terrain in the project's terrain colours."""
    fig = Figure(figsize=(12.0, 3.6), layout="constrained")
    axes = fig.subplots(1, len(ROBOT_LENGTH_PANELS), sharex=True)
    legs = sorted({r["legs"] for r in rows})
    for terrain in ordered_terrains(r["terrain"] for r in rows):
        mine = sorted((r for r in rows if r["terrain"] == terrain), key=lambda r: r["legs"])
        x = np.array([r["legs"] for r in mine], dtype=np.float64)
        color, style = TERRAIN_COLORS.get(terrain, "k"), TERRAIN_STYLES.get(terrain, "-")
        for ax, (stat, low, high, _) in zip(axes, ROBOT_LENGTH_PANELS, strict=True):
            y, lo, hi = (np.array([r[k] for r in mine], dtype=np.float64) for k in (stat, low, high))
            ax.fill_between(x, lo, hi, color=color, alpha=0.15, lw=0)
            ax.plot(x, y, color=color, ls=style, marker="o", ms=4, lw=1.4, label=terrain)
    for ax, (_, _, _, label) in zip(axes, ROBOT_LENGTH_PANELS, strict=True):
        ax.set_xlabel("number of legs (2 x segments)")
        ax.set_ylabel(label, fontsize=9)
        ax.set_xticks(legs)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle("Robot length: medians with 95% bands (success: Wilson), all trials of each length", fontsize=10)
    return fig


def robot_length_section(df: pd.DataFrame, figdir: Path, stem: str = "fig3d_robot_length") -> str:
    """Markdown of section 3d; writes ``figdir/stem.png|pdf`` when >= 2 robot lengths are present."""
    head = ["### 3d. Robot length", ""]
    counts = sorted(int(n) for n in df["n_segments"].unique()) if len(df) else []
    if len(counts) < 2:
        sentence = f"Only one robot length ({counts[0]} segments) in this sweep" if counts else "No trials"
        return "\n".join(head + [f"{sentence}: no robot-length figure.", ""])
    rows = robot_length_rows(df)
    save_figure(robot_length_figure(rows), figdir, stem)
    varied = [p for p in varied_parameters(df) if p not in DIFFICULTY_PARAMETERS]
    shapes = [p for p in varied_parameters(df) if p in DIFFICULTY_PARAMETERS]
    marginal = ""
    if varied or shapes:
        marginal = f" The curves are marginal over the varied parameters ({', '.join(varied + shapes)})."
    caption = (
        f"Fig. 3d. Success rate (95% Wilson band), median lock time of locked trials and median speed (bootstrap "
        f"95% bands; diverged trials left out) against the number of legs ({', '.join(str(2 * n) for n in counts)}), "
        f"one line per terrain. Each point pools every trial of its (robot length, terrain), all cases, not only the "
        f"reference setting.{marginal}"
    )
    table = _md_table(
        "terrain|segments|legs|n|success [95% Wilson]|locked|median lock time [95%]|median speed m/s [95%]".split("|"),
        [
            [
                r["terrain"],
                r["n_segments"],
                r["legs"],
                r["n"],
                f"{r['success']}/{r['n']} = {_fmt(r['rate'])} [{_fmt(r['low'])}, {_fmt(r['high'])}]",
                r["locked"],
                f"{_fmt(r['lock'])} [{_fmt(r['lock_low'])}, {_fmt(r['lock_high'])}]",
                f"{_fmt(r['speed'])} [{_fmt(r['speed_low'])}, {_fmt(r['speed_high'])}]",
            ]
            for r in rows
        ],
    )
    return "\n".join(head + [_figure_md(stem, caption), table])


# ----------------------------------------------------------------------------------------------
# 3e. Terrain difficulty.


def difficulty_parameters(df: pd.DataFrame) -> list[str]:
    """Terrain-shape parameters that take more than one value on the terrain they shape."""
    out = []
    for parameter, (terrain, _) in DIFFICULTY_PARAMETERS.items():
        if parameter in df and len(df):
            values = df.loc[df["terrain"] == terrain, parameter].to_numpy(np.float64)
            if np.unique(values[np.isfinite(values)]).size > 1:
                out.append(parameter)
    return out


def difficulty_curves(df: pd.DataFrame, parameter: str) -> list[dict]:
    """Success against ``parameter`` on the terrain it shapes, per robot length.

    Bins (:func:`.stats.parameter_bins`) come from all of that terrain's trials, so every robot
    length shares them. Returns one dict per non-empty (n_segments, bin), by segments then value:
    ``n_segments``, ``value`` (bin centre, the parameter's unit), ``n``, ``success``, ``rate``,
    ``low``, ``high`` (Wilson 95%)."""
    terrain = DIFFICULTY_PARAMETERS[parameter][0]
    sub = df[df["terrain"] == terrain]
    if not len(sub):
        return []
    index, centres = parameter_bins(sub[parameter].to_numpy(np.float64))
    ok = success_mask(sub)
    segments = sub["n_segments"].to_numpy(np.int64)
    rows = []
    for n in sorted(set(segments.tolist())):
        for b, centre in enumerate(centres):
            sel = (segments == n) & (index == b)
            if sel.any():
                rows.append({"n_segments": int(n), "value": float(centre), **_rate_stats(ok[sel])})
    return rows


def break_point(curve: Sequence[dict], direction: int, rate: float = BREAK_RATE) -> dict:
    """Where one robot length stops walking along a difficulty curve.

    Args:
        curve: its rows of :func:`difficulty_curves` (``value``, ``rate``).
        direction: +1 when larger values are harder, -1 when smaller ones are.
        rate: success rate below which it counts as not walking.

    Returns:
        ``breaks_at``: the easiest tested value whose success rate is below ``rate`` (NaN when
        none is); ``last_walking``: the value tested just easier than it, whose rate is at least
        ``rate`` (NaN when it breaks at the easiest value, or never); ``hardest``: the hardest
        value tested.
    """
    ordered = sorted(curve, key=lambda r: direction * r["value"])  # easiest first
    out = {"breaks_at": math.nan, "last_walking": math.nan, "hardest": ordered[-1]["value"] if ordered else math.nan}
    for i, r in enumerate(ordered):
        if r["rate"] < rate:
            out["breaks_at"] = r["value"]
            out["last_walking"] = ordered[i - 1]["value"] if i else math.nan
            break
    return out


def break_text(point: dict) -> str:
    if not np.isfinite(point["breaks_at"]):
        return f"walks at the hardest value tested ({_fmt(point['hardest'])})"
    text = f"below {BREAK_RATE:.0%} from {_fmt(point['breaks_at'])}"
    if np.isfinite(point["last_walking"]):
        return text + f" (last value at or above {BREAK_RATE:.0%}: {_fmt(point['last_walking'])})"
    return text + " (already at the easiest value tested)"


def difficulty_figure(curves: dict[str, list[dict]]) -> Figure:
    """One panel per terrain-shape parameter: success rate (Wilson band) against the parameter,
    one line per robot length; dotted: the paper's value (ControllerParams default); dashed:
    :data:`BREAK_RATE`."""
    defaults = _param_defaults()
    counts = sorted({r["n_segments"] for rows in curves.values() for r in rows})
    fig = Figure(figsize=(4.0 * len(curves) + 0.6, 3.6), layout="constrained")
    axes = fig.subplots(1, len(curves), squeeze=False)[0]
    for ax, (parameter, rows) in zip(axes, curves.items(), strict=True):
        terrain, direction = DIFFICULTY_PARAMETERS[parameter]
        for k, n in enumerate(counts):
            mine = [r for r in rows if r["n_segments"] == n]
            if not mine:
                continue
            x, y, lo, hi = (np.array([r[c] for r in mine]) for c in ("value", "rate", "low", "high"))
            color = _segment_color(counts, n)
            ax.fill_between(x, lo, hi, color=color, alpha=0.15, lw=0)
            ax.plot(x, y, color=color, marker=SEGMENT_MARKERS[k % len(SEGMENT_MARKERS)], ms=4, label=f"{2 * n} legs")
        paper = defaults.get(parameter, math.nan)
        if np.isfinite(paper):
            ax.axvline(paper, color="k", ls=":", lw=1.0)
            ax.annotate("paper", (paper, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -10),
                        textcoords="offset points", fontsize=8)  # fmt: skip
        ax.axhline(BREAK_RATE, color="0.5", ls="--", lw=0.8)
        harder = "harder ->" if direction > 0 else "<- harder"
        ax.set_xlabel(f"{parameter} on {terrain} ({harder})")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left" if direction > 0 else "lower right")
    axes[0].set_ylabel("success rate")
    fig.suptitle("Terrain difficulty: success with 95% Wilson bands, per robot length", fontsize=10)
    return fig


def difficulty_section(df: pd.DataFrame, figdir: Path, stem: str = "fig3e_difficulty") -> str:
    """Markdown of section 3e; writes ``figdir/stem.png|pdf`` when a terrain-shape parameter varies."""
    head = ["### 3e. Terrain difficulty", ""]
    parameters = difficulty_parameters(df)
    if not parameters:
        names = ", ".join(f"{p} ({t})" for p, (t, _) in DIFFICULTY_PARAMETERS.items())
        sentence = f"No terrain-shape parameter varies on its terrain ({names}): no difficulty figure."
        return "\n".join(head + [sentence, ""])
    curves = {p: difficulty_curves(df, p) for p in parameters}
    save_figure(difficulty_figure(curves), figdir, stem)
    defaults = _param_defaults()
    others = [p for p in varied_parameters(df) if p not in parameters]
    marginal = f", marginal over the other varied parameters ({', '.join(others)})" if others else ""
    caption = (
        f"Fig. 3e. Success rate (95% Wilson band) against each varied terrain-shape parameter "
        f"({', '.join(parameters)}), only on the terrain it shapes, one line per robot length; each point pools every "
        f"trial of that terrain, robot length and parameter value (continuous values in quantile bins){marginal}. "
        f"Dotted: the paper's value; dashed: {BREAK_RATE:.0%}."
    )
    breaks, points = [], []
    for parameter, rows in curves.items():
        terrain, direction = DIFFICULTY_PARAMETERS[parameter]
        for n in sorted({r["n_segments"] for r in rows}):
            mine = [r for r in rows if r["n_segments"] == n]
            point = break_point(mine, direction)
            breaks.append([parameter, terrain, n, 2 * n, _fmt(defaults.get(parameter)), len(mine), break_text(point)])
            for r in mine:
                rate = f"{r['success']}/{r['n']} = {_fmt(r['rate'])} [{_fmt(r['low'])}, {_fmt(r['high'])}]"
                points.append([parameter, n, _fmt(r["value"]), r["n"], rate])
    break_table = _md_table(
        ["parameter", "terrain", "segments", "legs", "paper value", "values tested", "where it stops walking"], breaks
    )
    point_table = _md_table(["parameter", "segments", "value", "n", "success [95% Wilson]"], points)
    return "\n".join(
        head + [_figure_md(stem, caption), "Where each robot length stops walking:", "", break_table, point_table]
    )


# ----------------------------------------------------------------------------------------------
# 3f. Parameter maps.


def map_pairs(df: pd.DataFrame, max_pairs: int = MAX_MAP_PAIRS) -> list[tuple[str, str]]:
    """Pairs of varied controller / physical parameters (not terrain-shape ones), the first
    ``max_pairs`` in PARAM_NAMES order."""
    varied = [p for p in varied_parameters(df) if p not in DIFFICULTY_PARAMETERS]
    return list(itertools.combinations(varied, 2))[:max_pairs]


def parameter_map(df: pd.DataFrame, x: str, y: str, x_bins=None, y_bins=None) -> dict:
    """Success rate and median lock time over the (x, y) bins of one group's trials.

    Args:
        df: the trials of one (terrain, robot length).
        x, y: parameter names.
        x_bins, y_bins: ``(bin index per row of df, bin centres)``; default
            :func:`.stats.parameter_bins` of ``df`` (pass bins of a larger table to share axes).

    Returns:
        ``x``, ``y``: bin centres (shapes (nx,), (ny,)); ``count``: trials per cell, (ny, nx);
        ``success``: success rate per cell (NaN where empty); ``lock``: median lock time (gait
        periods) of the cell's locked, non-diverged trials (NaN where none locked).
    """
    xi, xc = x_bins if x_bins is not None else parameter_bins(df[x].to_numpy(np.float64))
    yi, yc = y_bins if y_bins is not None else parameter_bins(df[y].to_numpy(np.float64))
    ok = success_mask(df)
    lock = np.where(_alive(df), df["lock_time_periods"].to_numpy(np.float64), np.nan)
    count = np.zeros((len(yc), len(xc)), dtype=np.int64)
    success = np.full(count.shape, np.nan)
    median_lock = np.full(count.shape, np.nan)
    for j, i in itertools.product(range(len(yc)), range(len(xc))):
        sel = (xi == i) & (yi == j)
        count[j, i] = int(sel.sum())
        if count[j, i]:
            success[j, i] = ok[sel].mean()
            finite = lock[sel][np.isfinite(lock[sel])]
            median_lock[j, i] = np.median(finite) if finite.size else np.nan
    return {"x": np.asarray(xc, np.float64), "y": np.asarray(yc, np.float64), "count": count, "success": success,
            "lock": median_lock}  # fmt: skip


def star_position(centres: np.ndarray, value: float, tested: np.ndarray) -> float | None:
    """Position of ``value`` on a heat-map axis whose cells are at 0, 1, ... (bin centres
    ``centres``): interpolated between the centres; None when it lies outside the tested range."""
    tested = np.asarray(tested, np.float64)
    tested = tested[np.isfinite(tested)]
    finite = np.isfinite(centres)
    if not tested.size or not finite.any() or not (tested.min() <= value <= tested.max()):
        return None
    return float(np.interp(value, np.asarray(centres)[finite], np.flatnonzero(finite)))


MAP_ROWS = (("success", "success rate", "viridis"), ("lock", "median lock time (periods)", "magma_r"))


def maps_figure(df: pd.DataFrame, pairs: Sequence[tuple[str, str]], groups: Sequence[tuple[str, int]]) -> Figure:
    """Per parameter pair two rows of heat maps (success rate, median lock time of locked
    trials), one column per (terrain, n_segments) group, a colorbar per row. Bins come from the
    whole table (shared by every panel); the number of trials is written in each cell's corner;
    cells with fewer than :data:`MIN_CELL_TRIALS` trials are hatched grey; the star marks the
    Table I defaults where they lie within the tested ranges."""
    from matplotlib import colormaps

    defaults = _param_defaults()
    nrows, ncols = len(MAP_ROWS) * len(pairs), len(groups)
    fig = Figure(figsize=(2.4 * ncols + 1.6, 2.3 * nrows + 0.6), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for p, (x, y) in enumerate(pairs):
        x_bins, y_bins = (parameter_bins(df[name].to_numpy(np.float64)) for name in (x, y))
        grids = []
        for terrain, n in groups:
            sel = ((df["terrain"] == terrain) & (df["n_segments"] == n)).to_numpy()
            grids.append(parameter_map(df[sel], x, y, (x_bins[0][sel], x_bins[1]), (y_bins[0][sel], y_bins[1])))
        star = (star_position(x_bins[1], defaults[x], df[x]), star_position(y_bins[1], defaults[y], df[y]))
        for r, (key, label, cmap_name) in enumerate(MAP_ROWS):
            row = len(MAP_ROWS) * p + r
            cmap = colormaps[cmap_name].with_extremes(bad="0.88")  # empty or low-n cells
            finite = np.concatenate([g[key][g["count"] >= MIN_CELL_TRIALS] for g in grids])
            finite = finite[np.isfinite(finite)]
            vmin, vmax = (0.0, 1.0) if key == "success" else (finite.min(), finite.max()) if finite.size else (0, 1)
            image = None
            for c, ((terrain, n), grid) in enumerate(zip(groups, grids, strict=True)):
                ax = axes[row, c]
                shown = np.where(grid["count"] >= MIN_CELL_TRIALS, grid[key], np.nan)
                image = ax.imshow(shown, origin="lower", aspect="auto", cmap=cmap, vmin=vmin, vmax=vmax)
                for (j, i), k in np.ndenumerate(grid["count"]):
                    if 0 < k < MIN_CELL_TRIALS:
                        ax.add_patch(Rectangle((i - 0.5, j - 0.5), 1, 1, fill=False, hatch="///", color="0.6", lw=0))
                    ax.text(i - 0.45, j + 0.45, str(k), fontsize=5, ha="left", va="top", color="0.25")
                if star[0] is not None and star[1] is not None:
                    ax.plot([star[0]], [star[1]], marker="*", ms=11, color="w", mec="k", ls="none")
                ax.set_xticks(range(len(grid["x"])), [_fmt(v, 2) for v in grid["x"]], fontsize=6, rotation=90)
                ax.set_yticks(range(len(grid["y"])), [_fmt(v, 2) for v in grid["y"]], fontsize=6)
                if row == 0:
                    ax.set_title(f"{terrain}, {n} seg", fontsize=8)
                if c == 0:
                    ax.set_ylabel(y, fontsize=8)
                if r == len(MAP_ROWS) - 1:
                    ax.set_xlabel(x, fontsize=8)
            fig.colorbar(image, ax=list(axes[row, :]), label=label, shrink=0.9).ax.tick_params(labelsize=7)
    fig.suptitle(f"Parameter maps (star: Table I defaults; hatched: fewer than {MIN_CELL_TRIALS} trials)", fontsize=10)
    return fig


def _tests_a_pair(df: pd.DataFrame, group: tuple[str, int], pairs: Sequence[tuple[str, str]]) -> bool:
    """Whether a (terrain, n_segments) group has trials with finite values of both parameters of some pair."""
    sub = df[(df["terrain"] == group[0]) & (df["n_segments"] == group[1])]
    return any((sub[x].notna() & sub[y].notna()).any() for x, y in pairs)


def maps_section(df: pd.DataFrame, figdir: Path, stem: str = "fig3f_maps") -> str:
    """Markdown of section 3f; writes ``figdir/stem.png|pdf`` when two or more controller or
    physical parameters vary."""
    head = ["### 3f. Parameter maps", ""]
    pairs = map_pairs(df)
    if not pairs:
        return "\n".join(head + ["Fewer than two controller or physical parameters vary: no parameter map.", ""])
    groups = [g for g in _groups(df) if _tests_a_pair(df, g, pairs)]
    shown = groups[:MAX_MAP_GROUPS]
    save_figure(maps_figure(df, pairs, shown), figdir, stem)
    varied = [p for p in varied_parameters(df) if p not in DIFFICULTY_PARAMETERS]
    all_pairs = math.comb(len(varied), 2)
    pooled = [p for p in varied_parameters(df) if len(pairs) == 1 and p not in pairs[0]]
    caption = (
        f"Fig. 3f. Heat maps of the success rate and of the median lock time of locked trials (gait periods) over "
        f"{len(pairs)} of {all_pairs} pairs of varied parameters ({'; '.join(f'{x} x {y}' for x, y in pairs)}), one "
        f"column per (terrain, robot length) that tests them ({len(shown)} of {len(groups)} groups, in display "
        f"order). Each cell pools every trial of its group in that pair of bins (continuous values in quantile bins), "
        f"marginal over the other "
        f"varied parameters{' (' + ', '.join(pooled) + ')' if pooled else ''}; corner numbers: trials per cell; "
        f"hatched grey: fewer than {MIN_CELL_TRIALS} trials; star: the Table I defaults (shown when within the tested "
        f"ranges)."
    )
    defaults = _param_defaults()
    rows = []
    for x, y in pairs:
        x_bins, y_bins = (parameter_bins(df[name].to_numpy(np.float64)) for name in (x, y))
        star = (star_position(x_bins[1], defaults[x], df[x]), star_position(y_bins[1], defaults[y], df[y]))
        for terrain, n in shown:
            sel = ((df["terrain"] == terrain) & (df["n_segments"] == n)).to_numpy()
            grid = parameter_map(df[sel], x, y, (x_bins[0][sel], x_bins[1]), (y_bins[0][sel], y_bins[1]))
            rated = np.where(grid["count"] >= MIN_CELL_TRIALS, grid["success"], np.nan)
            best = "-"
            if np.isfinite(rated).any():
                j, i = np.unravel_index(np.nanargmax(rated), rated.shape)
                where = f"{x} {_fmt(grid['x'][i])}, {y} {_fmt(grid['y'][j])}"
                best = f"{where}: {_fmt(rated[j, i])} (n={grid['count'][j, i]})"
            at_default = "outside the tested ranges"
            if star[0] is not None and star[1] is not None:
                i, j = int(round(star[0])), int(round(star[1]))
                at_default = f"{_fmt(grid['success'][j, i])} (n={grid['count'][j, i]})"
            cells = f"{int((grid['count'] >= MIN_CELL_TRIALS).sum())}/{grid['count'].size}"
            rows.append([f"{x} x {y}", terrain, n, int(sel.sum()), cells, best, at_default])
    table = _md_table(
        ["pair", "terrain", "segments", "trials", f"cells with >= {MIN_CELL_TRIALS} trials"]
        + ["highest success cell", "success in the Table I cell"],
        rows,
    )
    return "\n".join(head + [_figure_md(stem, caption), table])

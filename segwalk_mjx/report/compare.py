"""Do two sweeps agree? ``segwalk compare A B``: per case, success and the medians of lock time,
steady error and speed, with 95% intervals of the difference B - A.

The test a solver or contact setting must pass before it is used for science (issue 12: "the
sweep statistics agree within their confidence intervals"): run the same sweep with the shipped
settings (A) and the candidate (B) and compare. Cases are matched by robot length, terrain and
the values of every parameter either sweep varies. A difference *agrees* when its interval holds
0. With many comparisons about 5% disagree by chance alone at 95%; the summary says how many did.

Samples: success over all trials; lock time over locked trials; steady error over locked trials
that did not diverge; speed over trials that neither fell nor diverged. The steady error also
from the Hilbert phase (``steady_error_hilbert_rad``: no Phaser fit, the cross-check below),
where both tables have the column.

Steady error is measured with the case's Phaser, fitted on the case's first ``calibration_trials``
trials (its calibration block). Where A's and B's blocks are not the same trials, each side's fit
adds an offset shared by all its trials, which a bootstrap over trials leaves out: measured by
``scripts/calibration_spread.py`` (docs/BENCHMARKS.md, "Phaser calibration"), the median steady
error moves by a standard deviation of 0.3% (3 segments, flat), 7% (8 segments, flat) and 17%
(3 segments, floating; 28% with blocks of 32) from one block of 8 to another, while lock time and
speed do not move. Those verdicts are marked (``same_phaser_trials``); the Hilbert steady error
has no fit to move. Trials are the same when they draw the same randomness (``trial_id +
random_offset``): sweeps of the same cases in the same order, or a sweep of some of another's
cases with ``[sweep] random_offset``.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from segwalk_mjx.control.params import PARAM_NAMES
from segwalk_mjx.metrics.defaults import DEFAULT_CALIBRATION_TRIALS
from segwalk_mjx.report.stats import Z_95, ordered_terrains, success_mask, wilson_interval

N_BOOT = 2000
BOOT_BATCH = 200  # resamples drawn at once (memory: BOOT_BATCH x trials floats)


def _samples(df: pd.DataFrame) -> dict[str, np.ndarray]:
    lock = df["lock_time_periods"].to_numpy(np.float64)
    locked = np.isfinite(lock)
    diverged = df["diverged"].to_numpy(bool)
    fell = df["fell"].to_numpy(bool)
    out = {
        "lock_time_periods": lock[locked],
        "steady_error_mean_rad": df["steady_error_mean_rad"].to_numpy(np.float64)[locked & ~diverged],
        "speed_mps": df["speed_mps"].to_numpy(np.float64)[~diverged & ~fell],
    }
    if "steady_error_hilbert_rad" in df:  # tables written before the column lack it
        out["steady_error_hilbert_rad"] = df["steady_error_hilbert_rad"].to_numpy(np.float64)[locked & ~diverged]
    return out


PHASER_STATISTICS = ("steady_error_mean_rad",)  # those that move with the calibration block

STATISTICS = {
    "success": "success rate",
    "lock_time_periods": "median lock time (periods)",
    "steady_error_mean_rad": "median steady error (rad)",
    "steady_error_hilbert_rad": "median steady error, Hilbert phase (rad)",
    "speed_mps": "median speed (m/s)",
}


def proportion_difference(k_a: int, n_a: int, k_b: int, n_b: int, z: float = Z_95) -> tuple[float, float, float]:
    """p_b - p_a and its interval by Newcombe's hybrid score method (from the two Wilson
    intervals; sound at 0% and 100%, where the normal interval collapses)."""
    if n_a <= 0 or n_b <= 0:
        return (math.nan, math.nan, math.nan)
    pa, pb = k_a / n_a, k_b / n_b
    la, ua = wilson_interval(k_a, n_a, z)
    lb, ub = wilson_interval(k_b, n_b, z)
    d = pb - pa
    return (d, d - math.sqrt((pb - lb) ** 2 + (ua - pa) ** 2), d + math.sqrt((ub - pb) ** 2 + (pa - la) ** 2))


def median_difference(a, b, level: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """median(b) - median(a) and its percentile-bootstrap interval (each sample resampled on its
    own, ``N_BOOT`` times, seeded). NaN when either sample is empty."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size == 0 or b.size == 0:
        return (math.nan, math.nan, math.nan)
    rng = np.random.default_rng(seed)
    diffs = []
    for start in range(0, N_BOOT, BOOT_BATCH):
        m = min(BOOT_BATCH, N_BOOT - start)
        diffs.append(np.median(rng.choice(b, (m, b.size)), axis=1) - np.median(rng.choice(a, (m, a.size)), axis=1))
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(np.concatenate(diffs), [alpha, 1.0 - alpha])
    return (float(np.median(b) - np.median(a)), float(lo), float(hi))


def case_columns(a: pd.DataFrame, b: pd.DataFrame) -> list[str]:
    """Columns that name a case in both tables: robot length, terrain, and every parameter that
    takes more than one value in either table."""
    varied = [
        p
        for p in PARAM_NAMES
        if p in a and p in b and (a[p].nunique(dropna=False) > 1 or b[p].nunique(dropna=False) > 1)
    ]
    return ["n_segments", "terrain", *varied]


def calibration_block(group: pd.DataFrame, calibration_trials: int, random_offset: int = 0) -> frozenset[int]:
    """The trials a case's Phaser was fitted on, its first ``calibration_trials`` (sweep/config.py),
    named by the ids they draw their randomness by (``trial_id + random_offset``)."""
    ids = np.sort(group["trial_id"].to_numpy(np.int64))
    return frozenset(int(i) + random_offset for i in ids[:calibration_trials])


def compare_tables(
    a: pd.DataFrame,
    b: pd.DataFrame,
    seed: int = 0,
    calibration_trials: tuple[int, int] = (DEFAULT_CALIBRATION_TRIALS, DEFAULT_CALIBRATION_TRIALS),
    random_offsets: tuple[int, int] = (0, 0),
) -> tuple[pd.DataFrame, list[str]]:
    """One row per (case, statistic) present in both tables, and notes on the cases only one has.

    ``calibration_trials``, ``random_offsets``: A's and B's ``[metrics] calibration_trials`` and
    ``[sweep] random_offset``. Row columns: the case columns, ``statistic``, ``a``, ``b`` (the
    values), ``difference`` (b - a), ``low``, ``high`` (its 95% interval), ``agree`` (the interval
    holds 0; NA when either side has no sample), ``same_phaser_trials`` (A and B fitted the case's
    Phaser on the same trials), ``n_a``, ``n_b`` (trials of the case).
    """
    keys = case_columns(a, b)
    groups_a = dict(tuple(a.groupby(keys, sort=False)))
    groups_b = dict(tuple(b.groupby(keys, sort=False)))
    notes = [f"{_case_text(keys, k)}: only in A ({len(groups_a[k])} trials)" for k in groups_a if k not in groups_b]
    notes += [f"{_case_text(keys, k)}: only in B ({len(groups_b[k])} trials)" for k in groups_b if k not in groups_a]
    order = {t: i for i, t in enumerate(ordered_terrains(set(a["terrain"]) | set(b["terrain"])))}
    shared = sorted((k for k in groups_a if k in groups_b), key=lambda k: (k[0], order[k[1]], *k[2:]))
    rows = []
    for key in shared:
        ga, gb = groups_a[key], groups_b[key]
        same = calibration_block(ga, calibration_trials[0], random_offsets[0]) == calibration_block(
            gb, calibration_trials[1], random_offsets[1]
        )
        case = {**dict(zip(keys, key, strict=True)), "same_phaser_trials": same, "n_a": len(ga), "n_b": len(gb)}
        ka, kb = int(success_mask(ga).sum()), int(success_mask(gb).sum())
        d, lo, hi = proportion_difference(ka, len(ga), kb, len(gb))
        rows.append(
            {
                **case,
                "statistic": "success",
                "a": ka / len(ga),
                "b": kb / len(gb),
                "difference": d,
                "low": lo,
                "high": hi,
            }
        )
        sa, sb = _samples(ga), _samples(gb)
        for stat in (s for s in STATISTICS if s in sa and s in sb):
            d, lo, hi = median_difference(sa[stat], sb[stat], seed=seed)
            va = float(np.median(sa[stat])) if sa[stat].size else math.nan
            vb = float(np.median(sb[stat])) if sb[stat].size else math.nan
            rows.append({**case, "statistic": stat, "a": va, "b": vb, "difference": d, "low": lo, "high": hi})
    columns = [*keys, "statistic", "a", "b", "difference", "low", "high", "same_phaser_trials", "n_a", "n_b"]
    out = pd.DataFrame(rows, columns=columns)
    finite = np.isfinite(out["low"].to_numpy(float)) & np.isfinite(out["high"].to_numpy(float))
    agree = (out["low"] <= 0) & (out["high"] >= 0)
    out["agree"] = pd.array(np.where(finite, agree, pd.NA), dtype="boolean")
    return out, notes


def _other_phaser_trials(rows: pd.DataFrame) -> np.ndarray:
    """Rows of a Phaser statistic whose case's Phaser A and B fitted on different trials."""
    return (rows["statistic"].isin(PHASER_STATISTICS) & ~rows["same_phaser_trials"].astype(bool)).to_numpy()


def _case_text(keys: list[str], key: tuple) -> str:
    return ", ".join(f"{k} {v}" for k, v in zip(keys, key, strict=True))


def _num(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{x:.4g}"


def format_comparison(rows: pd.DataFrame, notes: list[str], name_a: str, name_b: str) -> str:
    """Markdown: a summary sentence, then one table row per comparison (disagreements in bold)."""
    judged = rows["agree"].dropna()
    n_bad = int((~judged.astype(bool)).sum())
    marked = _other_phaser_trials(rows)
    lines = [
        f"# Comparison: A = `{name_a}`, B = `{name_b}`",
        "",
        f"{n_bad} of {len(judged)} comparisons disagree at 95% (about {0.05 * len(judged):.1f} would by chance "
        f"alone){'' if len(judged) == len(rows) else f'; {len(rows) - len(judged)} without a sample on one side'}.",
        "",
    ]
    if marked.any():
        lines += [
            f"(*) {int(marked.sum())} steady error verdicts compare Phasers fitted on different trials: each fit's "
            "offset, shared by all of its sweep's trials (a standard deviation of 0.3-28% of the median, "
            "docs/BENCHMARKS.md), is outside their intervals. Sweeps of the same trials (the same cases in the same "
            "order, or `[sweep] random_offset`) leave it out.",
            "",
        ]
    skip = ("statistic", "a", "b", "difference", "low", "high", "agree", "same_phaser_trials", "n_a", "n_b")
    keys = [c for c in rows.columns if c not in skip]
    lines += [
        "| " + " | ".join([*keys, "statistic", "A", "B", "B - A [95%]", "trials A / B", "agree"]) + " |",
        "| " + " | ".join(["---"] * (len(keys) + 6)) + " |",
    ]
    for r, other in zip(rows.itertuples(index=False), marked, strict=True):
        r = r._asdict()
        verdict = "-" if pd.isna(r["agree"]) else ("yes" if r["agree"] else "**no**") + (" (*)" if other else "")
        interval = f"{_num(r['difference'])} [{_num(r['low'])}, {_num(r['high'])}]"
        lines.append(
            "| "
            + " | ".join(
                [
                    *(str(r[k]) for k in keys),
                    STATISTICS[r["statistic"]],
                    _num(r["a"]),
                    _num(r["b"]),
                    interval,
                    f"{r['n_a']} / {r['n_b']}",
                    verdict,
                ]
            )
            + " |"
        )
    if notes:
        lines += ["", "Cases in one sweep only:", "", *[f"- {n}" for n in notes]]
    return "\n".join(lines) + "\n"

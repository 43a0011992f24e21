"""Numbers of a trials table as the report prints them: formatting, Markdown tables, the outcome table."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from segwalk_mjx.report.stats import _groups, success_mask, wilson_interval
from segwalk_mjx.sweep.store import FIGURES


def _figure_md(stem: str, caption: str) -> str:
    """Markdown of a figure saved by ``save_figure`` under ``DIR/figures``: the PNG, the caption, a PDF link."""
    return f"![{stem}]({FIGURES}/{stem}.png)\n\n*{caption}* ([PDF]({FIGURES}/{stem}.pdf))\n"


def _fmt(x, digits: int = 3) -> str:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not np.isfinite(x):
        return "-"
    return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.3e}"


def _md_table(headers: list[str], rows: list[list]) -> str:
    if not rows:
        return "_(no rows)_\n"
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(" --- " for _ in headers) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(lines) + "\n"


def _median(values) -> float:
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else math.nan


def _quantile_text(values, digits: int = 3) -> str:
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if not x.size:
        return "-"
    q25, q50, q75 = np.quantile(x, [0.25, 0.5, 0.75])
    return f"{_fmt(q50, digits)} [{_fmt(q25, digits)}, {_fmt(q75, digits)}]"


def outcome_table(df: pd.DataFrame) -> pd.DataFrame:
    """One row per (terrain, n_segments): counts, success rate with Wilson CI, medians;
    ``left_terrain`` is "-" for rows written before that column existed (not computed)."""
    records = []
    ok = success_mask(df)
    for terrain, n in _groups(df):
        sel = ((df["terrain"] == terrain) & (df["n_segments"] == n)).to_numpy()
        sub = df[sel]
        alive = sub[~sub["diverged"]]
        total = int(sel.sum())
        k = int(ok[sel].sum())
        low, high = wilson_interval(k, total)
        records.append(
            {
                "terrain": terrain,
                "n_segments": int(n),
                "n": total,
                "cases": int(sub["case_id"].nunique()),
                "success": k,
                "success_rate": k / total if total else math.nan,
                "success_low": low,
                "success_high": high,
                "locked": int(np.isfinite(sub["lock_time_periods"].to_numpy(np.float64)).sum()),
                "lock_median": _median(alive["lock_time_periods"]),
                "steady_error_median": _median(alive["steady_error_mean_rad"]),
                "speed_median": _median(alive["speed_mps"]),
                "period_median": _median(alive["period_s"]),
                "fell": int(sub["fell"].sum()),
                "diverged": int(sub["diverged"].sum()),
                "left_terrain": int(sub["left_terrain"].sum()) if "left_terrain" in sub else "-",
            }
        )
    return pd.DataFrame.from_records(records)


def cap_text(cap) -> str:
    """``physics.contact_cap`` as the report says it: one number, or per robot length."""
    if isinstance(cap, dict):
        return ", ".join(f"{cap[n]} ({n} segments)" for n in sorted(cap, key=int)) + "; other lengths none"
    return str(cap)

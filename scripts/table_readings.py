"""Two readings of finished results tables that docs/BENCHMARKS.md and docs/results/README.md quote.

``paired A B``: for sweeps of the same trial ids (e.g. a physics candidate B against the shipped
A), per robot length, terrain and B's ``contact_cap_hit``, the median over trials of B's speed
over the same trial's speed in A: whether the trials a contact cap touched moved more than those
it left alone.

``spread DIR``: per robot length and terrain, the median and interquartile range of steady-error
columns over locked trials that did not diverge (the samples ``segwalk compare`` uses).

    python scripts/table_readings.py paired docs/results/paper_gpu docs/results/paper_8seg_fast_gpu
    python scripts/table_readings.py spread docs/results/paper_gpu
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd

from segwalk_mjx.report.stats import ordered_terrains

COLUMNS = ("steady_error_mean_rad", "steady_error_hilbert_rad")


def table(results_dir: str) -> pd.DataFrame:
    return pd.read_parquet(f"{results_dir}/trials.parquet")


def paired(a_dir: str, b_dir: str) -> pd.DataFrame:
    a, b = table(a_dir), table(b_dir)
    m = b.merge(a[["trial_id", "terrain", "speed_mps"]], on="trial_id", suffixes=("", "_a"))
    if not (m["terrain"] == m["terrain_a"]).all():
        raise SystemExit("the sweeps' trial ids name different cases: paired needs the same trials")
    m["speed_ratio"] = m["speed_mps"] / m["speed_mps_a"]
    hit = m["contact_cap_hit"] if "contact_cap_hit" in m else False
    return (
        m.assign(contact_cap_hit=hit)
        .groupby(["n_segments", "terrain", "contact_cap_hit"])["speed_ratio"]
        .agg(trials="size", median_speed_ratio="median")
    )


def spread(results_dir: str) -> pd.DataFrame:
    t = table(results_dir)
    t = t[np.isfinite(t["lock_time_periods"]) & ~t["diverged"].astype(bool)]
    rows = []
    for (n, terrain), g in t.groupby(["n_segments", "terrain"]):
        row = {"n_segments": n, "terrain": terrain}
        for c in (c for c in COLUMNS if c in g):
            q1, med, q3 = g[c].quantile([0.25, 0.5, 0.75])
            row[c] = f"{med:.4f} ({q1:.4f}-{q3:.4f})"
        rows.append(row)
    order = {name: i for i, name in enumerate(ordered_terrains(t["terrain"].unique()))}
    return pd.DataFrame(rows).sort_values(
        ["n_segments", "terrain"], key=lambda s: s.map(order) if s.name == "terrain" else s
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="reading", required=True)
    p = sub.add_parser("paired", help="B's speed over A's, trial by trial, by contact_cap_hit")
    p.add_argument("a"), p.add_argument("b")
    s = sub.add_parser("spread", help="median (IQR) of the steady-error columns per case")
    s.add_argument("dir")
    args = ap.parse_args()
    with pd.option_context("display.width", 160, "display.max_rows", 200):
        print(paired(args.a, args.b) if args.reading == "paired" else spread(args.dir).to_string(index=False))


if __name__ == "__main__":
    main()

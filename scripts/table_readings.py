"""Readings of finished results directories that docs/BENCHMARKS.md and docs/results/README.md quote.

``paired A B``: for sweeps of the same trials (the same ``trial_id + random_offset``; e.g. a
physics candidate B against the shipped A), per robot length, terrain and B's
``contact_cap_hit``, the median over trials of B's speed over the same trial's speed in A:
whether the trials a contact cap touched moved more than those it left alone.

``spread DIR``: per robot length and terrain, the median and interquartile range of steady-error
columns over locked trials that did not diverge (the samples ``segwalk compare`` uses).

``pace DIR``: from the ledger and the manifest, per chunk its session, when its rollout was back
on the host (s after the session started), the gap since the chunk before in that session and the
env-steps per second over that gap (the device's pace); per session its wall time, env-steps and
their rate (start and compiles included). Two chunks back within a second of each other were
queued together and the first collected late (the host was busy): their gap says nothing and
gets no rate; read the pair's rate over the gap before the first.

    python scripts/table_readings.py paired docs/results/paper_gpu docs/results/paper_8seg_fast_gpu
    python scripts/table_readings.py spread docs/results/paper_gpu
    python scripts/table_readings.py pace docs/results/paper_3seg_cap12_gpu
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd

from segwalk_mjx.report.stats import ordered_terrains

COLUMNS = ("steady_error_mean_rad", "steady_error_hilbert_rad")


def table(results_dir: str) -> pd.DataFrame:
    return pd.read_parquet(f"{results_dir}/trials.parquet")


def stored(results_dir: str):
    """(the Sweep a results directory ran, as its manifest stores it, overrides included; its
    ResultsDir; the manifest)."""
    from segwalk_mjx.sweep.config import sweep_from_dict
    from segwalk_mjx.sweep.store import ResultsDir

    store = ResultsDir(results_dir)
    manifest = store.read_manifest()
    return sweep_from_dict(manifest["sweep"], source=str(store.manifest_path)), store, manifest


def random_ids(results_dir: str, t: pd.DataFrame) -> pd.Series:
    """The ids a directory's trials drew their randomness by (``trial_id + random_offset``)."""
    return t["trial_id"] + stored(results_dir)[0].random_offset


def paired(a_dir: str, b_dir: str) -> pd.DataFrame:
    a, b = table(a_dir), table(b_dir)
    a, b = a.assign(random_id=random_ids(a_dir, a)), b.assign(random_id=random_ids(b_dir, b))
    m = b.merge(a[["random_id", "n_segments", "terrain", "speed_mps"]], on="random_id", suffixes=("", "_a"))
    if not ((m["terrain"] == m["terrain_a"]) & (m["n_segments"] == m["n_segments_a"])).all():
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


def pace(results_dir: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    sweep, store, manifest = stored(results_dir)
    steps = {
        c.chunk_id: len(c.trial_ids) * sweep.sim_config(c.n_segments, c.duration_s).n_steps for c in sweep.chunks()
    }
    ledger = store.read_ledger()
    starts = [s["start_epoch"] for s in manifest["sessions"]]
    rows, last = [], {}
    for e in sorted(ledger, key=lambda e: e["collected_t"]):
        k = e["session"]
        back = e["collected_t"] - starts[k]
        gap = back - last.get(k, np.nan)
        last[k] = back
        n = steps[e["chunk"]]
        rows.append(
            dict(
                chunk=e["chunk"],
                session=k,
                env_steps=n,
                back_s=round(back, 1),
                gap_s=round(gap, 1),
                env_steps_per_s=round(n / gap) if gap >= 1 else np.nan,
            )
        )
    chunks = pd.DataFrame(rows)
    sessions = chunks.groupby("session")["env_steps"].sum().to_frame()
    sessions["wall_s"] = [manifest["sessions"][k]["wall_s"] for k in sessions.index]
    sessions["env_steps_per_s"] = (sessions["env_steps"] / sessions["wall_s"]).round()
    return chunks, sessions


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="reading", required=True)
    p = sub.add_parser("paired", help="B's speed over A's, trial by trial, by contact_cap_hit")
    p.add_argument("a"), p.add_argument("b")
    s = sub.add_parser("spread", help="median (IQR) of the steady-error columns per case")
    s.add_argument("dir")
    c = sub.add_parser("pace", help="per chunk and session: when rollouts came back, env-steps per second")
    c.add_argument("dir")
    args = ap.parse_args()
    with pd.option_context("display.width", 160, "display.max_rows", 200):
        if args.reading == "paired":
            print(paired(args.a, args.b))
        elif args.reading == "spread":
            print(spread(args.dir).to_string(index=False))
        else:
            chunks, sessions = pace(args.dir)
            print(chunks.to_string(index=False), sessions, sep="\n\n")


if __name__ == "__main__":
    main()

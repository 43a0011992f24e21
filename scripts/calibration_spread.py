"""How much does a case's median steady error depend on which trials calibrated its Phaser?

A sweep fits one Phaser per case on the case's first ``calibration_trials`` (8) trials
(``engine`` docstring, point 3) and computes every trial's phase metrics (``steady_error_mean_rad``,
``lock_time_periods``) with it, so a different calibration block can shift a whole case's
medians by one shared offset that a per-trial bootstrap of those medians cannot see. This script
runs one case through the engine itself (``run_sweep``, every time series kept), fits a Phaser on
each of B disjoint blocks of ``--calibration-trials`` trials exactly as the engine does
(``runner.fit_phaser_arrays`` on ``_Run.trial_obs``; ``_Run`` is the runner's private per-run
state, used so that the rows are the engine's own) and summarises the same held-out trials under
each (``_Run.summarize``), so the spread of the medians across blocks is the calibration's alone
(same trials, same physics). It sets that spread beside the bootstrap 95% half-width of one
block's median, and checks that block 0 reproduces the engine's own Phaser file and rows.
Measured: docs/BENCHMARKS.md, "Phaser calibration".

    JAX_PLATFORMS=cpu .venv/bin/python scripts/calibration_spread.py   # ~3 min on 2 cores (3 segments)
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
METRICS = ("steady_error_mean_rad", "lock_time_periods", "speed_mps")
TS_EXTRAS = ("trial_id", "case_id", "seed", "n_segments", "terrain", "sample_dt")  # added by the store


def make_sweep(args):
    """sweeps/quick.toml (Table I, paper physics, obs_every 20, 20 s) as one case of K trials,
    one chunk, every time series kept at every sample."""
    from segwalk_mjx.sweep import sweep_from_dict

    data = tomllib.loads((REPO / "sweeps" / "quick.toml").read_text())
    data["sweep"].update(
        name="calibration_spread",
        description="Phaser calibration-block spread",
        seed=args.seed,
        trials=args.trials,
        chunk_size=args.trials,
    )
    data["robot"]["segments"] = [args.segments]
    data["terrain"]["kinds"] = [args.terrain]
    data["output"].update(timeseries_trials=args.trials, timeseries_every=1)
    data.setdefault("metrics", {})["calibration_trials"] = args.calibration_trials
    return sweep_from_dict(data, source="calibration_spread")


def stored_obs(store, ids) -> dict:
    """The batched rollout dict of trials ``ids``, rebuilt from their kept time series."""
    series = [store.read_timeseries(int(t)) for t in ids]
    keys = [k for k in series[0] if k not in TS_EXTRAS and not k.startswith("param_")]
    obs = {k: np.stack([s[k] for s in series]) for k in keys if k != "time"}
    obs["time"] = series[0]["time"]
    return obs


def spread(values) -> dict:
    v = np.asarray(values, np.float64)
    mean = float(np.mean(v))
    rng, std = float(v.max() - v.min()), float(np.std(v, ddof=1)) if len(v) > 1 else 0.0
    return {
        "mean": mean,
        "max_minus_min": rng,
        "std": std,
        "rel_max_minus_min": rng / mean if mean else float("nan"),
        "rel_std": std / mean if mean else float("nan"),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=40, help="trials K of the case (ids 0..K-1)")
    ap.add_argument("--segments", type=int, default=3)
    ap.add_argument("--terrain", default="flat")
    ap.add_argument("--heldout", type=int, default=8, help="last trials scored under every block's Phaser")
    ap.add_argument("--calibration-trials", type=int, default=8, help="trials per calibration block ([metrics])")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--out", type=Path, default=Path("/tmp/calib"))
    args = ap.parse_args()

    import pandas as pd

    from segwalk_mjx.report.stats import bootstrap_median_ci
    from segwalk_mjx.sweep import ResultsDir, Runtime, run_sweep
    from segwalk_mjx.sweep.runner import _Run, fit_phaser_arrays

    t0 = time.time()
    sweep = make_sweep(args)
    m, case = sweep.calibration_count, sweep.cases[0]
    n_blocks = (args.trials - args.heldout) // m
    if n_blocks < 2:
        raise SystemExit(f"--trials {args.trials} leaves {n_blocks} calibration block(s) of {m}; need >= 2")
    ids = case.trial_ids
    blocks, held = [ids[b * m : (b + 1) * m] for b in range(n_blocks)], ids[n_blocks * m :]

    # 1. The engine runs the case (a complete run in the same directory is reused).
    run_dir = args.out / f"run_{args.segments}seg_{args.terrain}_{args.trials}_cal{m}_seed{args.seed}"
    reused = run_sweep(sweep, run_dir, runtime=Runtime(device="cpu"), progress=False).get("status") != "complete"
    t_run = time.time() - t0
    store = ResultsDir(run_dir)
    engine_rows = pd.read_parquet(store.trials_path).set_index("trial_id").loc[held]
    run = _Run(sweep, store, store.read_manifest(), nan_trial_ids=(), progress=False, log=print)

    # 2. One Phaser per block, the held-out trials' rows under each.
    held_obs = stored_obs(store, held)
    rows, check = [], {}
    for b, block in enumerate(blocks):
        block_obs = stored_obs(store, block)
        arrays, phaser = fit_phaser_arrays(
            [run.trial_obs(block_obs, i) for i in range(len(block))], sweep.metrics["phaser_order"]
        )
        run.phasers[case.case_id] = phaser  # None (failed fit): summarize gives NaN phase metrics
        rows.append(run.summarize(held, held_obs).set_index("trial_id"))
        if b == 0:  # the engine's calibration block: its Phaser file and its rows
            saved = store.read_phaser(case.case_id).phaser.to_dict()
            check["phaser_identical"] = bool(
                all(np.array_equal(np.asarray(saved[k]), np.asarray(arrays[k])) for k in saved)
            )
            check.update(
                {
                    f"max_abs_diff_{k}": float(
                        np.nanmax(np.abs(rows[0][k].to_numpy() - engine_rows[k].to_numpy()), initial=0.0)
                    )
                    for k in METRICS
                }
            )

    # 3. Medians per block, their spread, and the per-trial bootstrap of block 0 for comparison.
    result = {
        "settings": {
            **vars(args),
            "out": str(args.out),
            "calibration_trials": m,
            "blocks": [[int(b[0]), int(b[-1])] for b in blocks],
            "heldout_ids": [int(held[0]), int(held[-1])],
            "run_dir": str(run_dir),
        },
        "engine_check": check,
        "metrics": {},
    }
    for k in METRICS:
        values = [r[k].to_numpy(np.float64) for r in rows]
        medians = [bootstrap_median_ci(v, n_boot=2000, seed=0)[0] for v in values]
        med0, lo, hi = bootstrap_median_ci(values[0], n_boot=2000, seed=0)
        shifts = [float(np.nanmedian(v - values[0])) for v in values]  # paired, per trial, vs block 0
        result["metrics"][k] = {
            "block_medians": medians,
            "finite_per_block": [int(np.isfinite(v).sum()) for v in values],
            "median_paired_shift_vs_block0": shifts,
            "spread": spread(medians),
            "block0_bootstrap95": {
                "median": med0,
                "low": lo,
                "high": hi,
                "half_width": (hi - lo) / 2,
                "rel_half_width": (hi - lo) / 2 / med0 if med0 else float("nan"),
            },
        }
    result["wall_s"] = {"engine_run": round(t_run, 1), "engine_run_reused": reused, "total": round(time.time() - t0, 1)}

    print(
        f"{args.segments} segments, {args.terrain}, {args.trials} trials (seed {args.seed}); blocks of {m}: "
        f"{result['settings']['blocks']}; held-out trials {int(held[0])}-{int(held[-1])}"
    )
    print(f"engine check (block 0 vs the sweep's own Phaser and rows): {check}")
    for k, r in result["metrics"].items():
        s, bs = r["spread"], r["block0_bootstrap95"]
        print(f"\n{k}: block medians " + ", ".join(f"{x:.6g}" for x in r["block_medians"]))
        print(
            "  paired per-trial shift vs block 0 (median): "
            + ", ".join(f"{x:+.3g}" for x in r["median_paired_shift_vs_block0"])
        )
        print(
            f"  spread across blocks: max-min {s['max_minus_min']:.3g} ({100 * s['rel_max_minus_min']:.2f}% of mean "
            f"{s['mean']:.6g}), std {s['std']:.3g} ({100 * s['rel_std']:.2f}%)"
        )
        print(
            f"  block 0 bootstrap 95% CI [{bs['low']:.6g}, {bs['high']:.6g}], half-width {bs['half_width']:.3g} "
            f"({100 * bs['rel_half_width']:.2f}% of its median; n = {len(held)} trials)"
        )
    wall = result["wall_s"]
    print(f"\nwall: engine run {wall['engine_run']} s{' (reused)' if reused else ''}, total {wall['total']} s")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "result.json").write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out / 'result.json'}")


if __name__ == "__main__":
    main()

"""Row (e) of ``segwalk bench``: a real sweep end to end, through the code of ``segwalk run``
(compile, Phaser calibration, rollouts, metrics, writes), timed by the wall clock.

Its env-steps/s counts the real trials' physics steps (padding not counted) over the whole wall
time, compile included: what a user gets. ``kernel_share`` sets it against rows (a): the time
the benchmarked kernel alone would need for the same steps, over the wall time (1.0: nothing but
the kernel; the throughput target is at least 0.85).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import tempfile
import time
from pathlib import Path

ROW = "e_end_to_end"


def check_out_dir(out_dir) -> None:
    """Row (e) times one whole run: a results directory that exists already would be a resume."""
    if out_dir is not None and Path(out_dir).exists():
        raise FileExistsError(f"--end-to-end-out {out_dir} exists: row (e) times a whole run, not a resume")


def bench_end_to_end(sweep_path, trials: int | None = None, runtime=None, out_dir=None) -> dict:
    """Run ``sweep_path`` (``trials`` per case if given) into ``out_dir`` (kept, for ``segwalk
    compare``; it must not exist yet, so the row times one whole run, never a resume) or, when
    None, a temporary directory; one row."""
    import numpy as np
    import pandas as pd

    from segwalk_mjx.sweep.config import load_sweep
    from segwalk_mjx.sweep.cost import estimate
    from segwalk_mjx.sweep.engine import run_sweep

    sweep = load_sweep(sweep_path, trials=trials)
    cost = estimate(sweep)
    check_out_dir(out_dir)
    with tempfile.TemporaryDirectory() if out_dir is None else contextlib.nullcontext() as tmp:
        out = Path(tmp) / "run" if out_dir is None else Path(out_dir)
        t0 = time.perf_counter()
        run_sweep(sweep, out, runtime=runtime, progress=False, log=lambda msg: None)
        wall = time.perf_counter() - t0
        table = pd.read_parquet(out / "trials.parquet")
        manifest = json.loads((out / "manifest.json").read_text())
    return dict(
        row=ROW,
        sweep=str(sweep_path),
        n_segments=list(sweep.segments),
        terrain=",".join(sweep.terrains),
        batch=sweep.chunk_size,
        trials=sweep.n_trials,
        wall_s=wall,
        steps_per_s=cost.env_steps_real / wall,
        env_steps=cost.env_steps_real,
        padded_env_steps=cost.env_steps,
        compiled_simulators=sweep.compiled_simulators(),
        groups=[dict(n_segments=g.n_segments, trials=g.trials, steps_per_trial=g.steps_per_trial) for g in cost.groups],
        diverged=int(np.sum(table["diverged"])),
        results_complete=manifest.get("status") == "complete",
        # Per robot length when the cap is (physics.contact_cap = {8 = 32}): then no single
        # setting of rows (a) matches and kernel_share says None.
        physics={**dataclasses.asdict(sweep.physics), "contact_cap": sweep.resolved["physics"]["contact_cap"]},
        results_dir=str(out_dir) if out_dir is not None else None,
    )


def kernel_share(row: dict, rows: list[dict], kernel_physics: dict | None = None) -> float | None:
    """Kernel time for ``row``'s steps (rows (a) at its batch, per robot length) over its wall
    time; None when a robot length of the sweep has no row (a) at that batch, or when the rows (a)
    ran other physics settings (``kernel_physics``: the bench's) than the sweep."""
    if kernel_physics is not None and any(row["physics"].get(k) != v for k, v in kernel_physics.items()):
        return None
    seconds = 0.0
    for g in row["groups"]:
        kernel = [r for r in rows if r["row"] == "a_engine" and r["n_segments"] == g["n_segments"]]
        at_batch = [r for r in kernel if r["batch"] == row["batch"]]
        if not at_batch:
            return None
        rate = max(r["steps_per_s"] for r in at_batch)
        seconds += g["trials"] * g["steps_per_trial"] / rate
    return seconds / row["wall_s"]

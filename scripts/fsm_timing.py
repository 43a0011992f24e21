"""Per segment, how long each yaw state lasts in the kept time series of a results directory.

Why the head needs its delay (docs/CONTROLLER.md): SYNC can only hold a follower back, so the
head must be the slowest oscillator in the chain. This prints, per kept trial, each segment's
mean SYNC wait and mean stroke (WAIT_RISE + SWING + WAIT_FALL) after ``--from`` seconds, read from
``yaw_code``, beside the trial's head_sync_delay and steady worst-pair error. A follower whose
stroke is as long as the head's delay plus stroke never waits, and lags its front neighbour.

Usage: python scripts/fsm_timing.py RESULTS_DIR [--terrain flat] [--from 8]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from segwalk_mjx.report.report import load_results

SYNC, WAIT_RISE, SWING, WAIT_FALL = range(4)  # yaw code % 4 (segwalk_mjx.control.fsm)


def state_durations(code: np.ndarray, time: np.ndarray, start: float) -> dict[int, float]:
    """Mean duration (s) of each yaw state (code % 4) over the runs that start after ``start``
    and end before the record does."""
    edges = np.flatnonzero(np.diff(code) != 0) + 1
    bounds = np.concatenate([[0], edges, [len(code)]])
    runs: dict[int, list[float]] = {}
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        if time[a] >= start and b < len(code):
            runs.setdefault(int(code[a]) % 4, []).append(time[b] - time[a])
    return {state: float(np.mean(v)) for state, v in runs.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results_dir", type=Path)
    p.add_argument("--terrain", nargs="*", default=None, help="terrains to show (default: all)")
    p.add_argument("--from", dest="start", type=float, default=8.0, help="skip the first seconds (transient)")
    args = p.parse_args(argv)
    trials = load_results(args.results_dir).trials.set_index("trial_id")
    paths = sorted((args.results_dir / "timeseries").glob("trial_*.npz"))
    shown = 0
    for path in paths:
        z = np.load(path)
        terrain = str(z["terrain"])
        if args.terrain and terrain not in args.terrain:
            continue
        tid = int(z["trial_id"])
        cells = []
        for seg in range(z["yaw_code"].shape[1]):
            d = state_durations(z["yaw_code"][:, seg], z["time"], args.start)
            stroke = sum(d.get(s, np.nan) for s in (WAIT_RISE, SWING, WAIT_FALL))
            cells.append(f"seg {seg}: sync {d.get(SYNC, 0.0):.2f} stroke {stroke:.2f}")
        pair = trials.loc[tid].get("steady_pair_error_mean_rad", np.nan) if tid in trials.index else np.nan
        print(
            f"trial {tid} {terrain} head delay {float(z['param_head_sync_delay']):.2f} s | "
            + " | ".join(cells)
            + f" | steady worst-pair error {pair:.2f} rad"
        )
        shown += 1
    if not shown:
        print(f"no kept time series in {args.results_dir / 'timeseries'}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Heading and progress of every kept time series of a results directory, per terrain.

Why the hexapod falls on the hill and the stairs: this prints, for each kept trial, the body's
heading (segment 0 minus the last segment, unwrapped, smoothed over 2 s to remove the stride's
wobble) and the centroid's x at fixed times, and whether the trial fell. On flat ground a
hexapod keeps the heading its first strides gave it; on the uphill it turns away from the fall
line within a few seconds and then rolls over sideways.

Usage: python scripts/heading_before_falls.py RESULTS_DIR [--terrain hill] [--times 3 6 9 12 15 18]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from segwalk_mjx.report.report import load_results


def smoothed_heading_deg(seg_pos: np.ndarray, time: np.ndarray, window_s: float = 2.0) -> tuple:
    """(heading deg, time s) of a (T, N, 3) segment-position series, moving mean over ``window_s``."""
    axis = seg_pos[:, 0] - seg_pos[:, -1]
    heading = np.degrees(np.unwrap(np.arctan2(axis[:, 1], axis[:, 0])))
    k = max(1, int(round(window_s / (time[1] - time[0]))))
    smooth = np.convolve(heading, np.ones(k) / k, mode="valid")
    return smooth, time[k // 2 : k // 2 + len(smooth)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results_dir", type=Path)
    p.add_argument("--terrain", nargs="*", default=None, help="terrains to show (default: all)")
    p.add_argument("--times", type=float, nargs="+", default=[3, 6, 9, 12, 15, 18], help="sample times, s")
    args = p.parse_args(argv)
    trials = load_results(args.results_dir).trials.set_index("trial_id")  # a partial run: its chunk tables
    rows = []
    for path in sorted((args.results_dir / "timeseries").glob("trial_*.npz")):
        z = np.load(path)
        terrain = str(z["terrain"])
        if args.terrain and terrain not in args.terrain:
            continue
        tid = int(z["trial_id"])
        heading, t_mid = smoothed_heading_deg(z["seg_pos"], z["time"])
        x = z["seg_pos"].mean(axis=1)[:, 0]
        row = {
            "trial_id": tid,
            "segments": int(z["n_segments"]),
            "terrain": terrain,
            "fell": bool(trials.loc[tid, "fell"]),
        }
        for t in args.times:
            row[f"heading@{t:g}s"] = int(round(heading[np.argmin(abs(t_mid - t))]))
            row[f"x@{t:g}s"] = round(float(x[np.argmin(abs(z["time"] - t))]), 2)
        rows.append(row)
    if not rows:
        print(f"no kept time series in {args.results_dir / 'timeseries'}")
        return 1
    print(pd.DataFrame(rows).to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

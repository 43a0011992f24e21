"""Time (or profile) the summary metrics of one realistic chunk, as docs/BENCHMARKS.md quotes.

The chunk: the kept time series of ``docs/results/paper_gpu_3seg/run_dir.tgz`` for one case
(default 4, the 3-segment stairs, 70 s), each sample repeated 5 times (the kept series are at
5 Hz, a sweep summarises 25 Hz) and each trial repeated up to ``--trials``; that case's Phaser
from the same directory. ``--save FILE`` pickles the records, so two versions of the code can be
compared bit for bit (run this script from each checkout, then ``--compare A B``).

Usage:
  python scripts/summary_timing.py [--case 4] [--trials 1000] [--threads N] [--profile] [--save F]
  python scripts/summary_timing.py --compare A.pkl B.pkl
"""

from __future__ import annotations

import argparse
import cProfile
import glob
import pickle
import pstats
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
KEYS = ("seg_pos", "seg_zaxis", "foot_pos", "yaw", "roll", "contact", "yaw_code", "leg_code", "ground_z")


def chunk(run_dir: Path, case: int, trials: int) -> dict:
    files = sorted(glob.glob(str(run_dir / "timeseries" / f"trial_{case:03d}*.npz")))
    series = [dict(np.load(f)) for f in files]
    reps = max(1, trials // len(series))
    obs = {}
    for key in (*KEYS, "diverged_series"):
        arr = np.stack([np.repeat(s[key], 5, axis=0) for s in series])
        obs["diverged" if key == "diverged_series" else key] = np.tile(arr, (reps,) + (1,) * (arr.ndim - 1))
    obs["time"] = np.arange(obs["seg_pos"].shape[1]) * 0.04
    return obs


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--case", type=int, default=4)
    p.add_argument("--trials", type=int, default=1000)
    p.add_argument("--threads", type=int, help="summarize_batch threads (default: its own)")
    p.add_argument("--profile", action="store_true", help="cProfile, the 25 costliest calls")
    p.add_argument("--save", metavar="FILE", help="pickle the records")
    p.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare two --save files bit for bit")
    args = p.parse_args()
    if args.compare:
        a, b = (pickle.loads(Path(f).read_bytes()) for f in args.compare)
        differ = [k for k in a if not np.array_equal(np.asarray(a[k]), np.asarray(b[k]), equal_nan=True)]
        print(f"{len(a)} fields, differing: {differ or 'none'}")
        return
    from segwalk_mjx.metrics.phaser import Phaser
    from segwalk_mjx.metrics.summary import summarize_batch
    from segwalk_mjx.model import dims

    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(ROOT / "docs" / "results" / "paper_gpu_3seg" / "run_dir.tgz") as tar:
            tar.extractall(tmp, filter="data")
        run_dir = Path(tmp) / "runs" / "paper_gpu"
        obs = chunk(run_dir, args.case, args.trials)
        phaser = Phaser.from_dict(dict(np.load(run_dir / "phasers" / f"case_{args.case:06d}.npz", allow_pickle=True)))
    options = dict(nominal_height=0.1, body_length=obs["seg_pos"].shape[2] * dims.SEGMENT_SPACING)
    if args.threads is not None:
        options["threads"] = args.threads
    print(f"chunk: {obs['seg_pos'].shape[0]} trials x {obs['seg_pos'].shape[1]} samples, case {args.case}")
    profile = cProfile.Profile() if args.profile else None
    t0 = time.perf_counter()
    if profile:
        profile.enable()
    records = summarize_batch(obs, phaser, **options)
    if profile:
        profile.disable()
    print(f"summarize_batch: {time.perf_counter() - t0:.2f} s")
    if profile:
        pstats.Stats(profile).sort_stats("cumulative").print_stats(25)
    if args.save:
        Path(args.save).write_bytes(pickle.dumps(records))


if __name__ == "__main__":
    main()

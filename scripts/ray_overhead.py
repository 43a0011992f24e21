"""Wall time of one tiny sweep run locally and through ``--ray`` on the same machine, alternating.

    python scripts/ray_overhead.py --ray HOST:PORT [--reps 2] [--work DIR]

Start the cluster first (docs/CLUSTER.md, "By hand"; the workers need ``JAX_PLATFORMS=cpu`` and
the ``SEGWALK_CACHE_DIR`` this script uses, ``DIR/cache``, in their environment). A warm-up local
run fills the compilation cache, so every timed run loads compiled code. Prints one line per run
and the medians; each run's wall time is measured around the ``segwalk`` process (imports,
connecting, workers starting and the chunks) and also read from its manifest (the run itself).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

# The sweep of tests/test_ray.py: 2 cases x 4 trials of 2 s, 4 chunks of 2 trials.
SWEEP = """
[sweep]
name = "ray-overhead"
seed = 3
trials = 4
chunk_size = 2
duration_s = 2.0
[robot]
segments = 3
[sim]
obs_every = 20
[terrain]
kinds = ["flat", "rough"]
[params]
delta_phi = {uniform = [0.4, 0.7]}
[metrics]
calibration_trials = 2
transient_s = 0.5
[output]
timeseries_trials = 1
"""


def run(env, out: Path, *extra) -> tuple[float, float]:
    t = time.time()
    cmd = [sys.executable, "-m", "segwalk_mjx.cli", "run", out.parent / "sweep.toml", "--out", out, "--no-progress"]
    res = subprocess.run([str(c) for c in [*cmd, *extra]], env=env, capture_output=True, text=True)
    wall = time.time() - t
    if res.returncode != 0:
        sys.exit(f"{out}: exit {res.returncode}\n{res.stderr[-3000:]}")
    return wall, json.loads((out / "manifest.json").read_text())["wall_s"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ray", required=True, metavar="ADDRESS", help="the running cluster's head, HOST:PORT")
    ap.add_argument("--reps", type=int, default=2, help="timed runs of each kind")
    ap.add_argument("--work", default="/tmp/segwalk_ray_overhead", help="sweep, results and compilation cache")
    args = ap.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    (work / "sweep.toml").write_text(SWEEP)
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "SEGWALK_CACHE_DIR": str(work / "cache")}
    stamp = time.strftime("%H%M%S")
    run(env, work / f"warmup-{stamp}")
    times = {"local": [], "ray": []}
    for i in range(args.reps):
        for kind in ("local", "ray"):
            out = work / f"{kind}-{stamp}-{i}"
            wall, inner = run(env, out, *(["--ray", args.ray] if kind == "ray" else []))
            times[kind].append((wall, inner))
            print(f"{kind:5s} run {i}: process {wall:6.1f} s, manifest wall_s {inner:6.1f} s", flush=True)
    for kind, got in times.items():
        print(
            f"{kind:5s} median: process {statistics.median(w for w, _ in got):.1f} s, "
            f"manifest {statistics.median(m for _, m in got):.1f} s"
        )


if __name__ == "__main__":
    main()

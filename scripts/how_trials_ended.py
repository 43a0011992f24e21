"""How the trials of a results directory ended, per robot length and terrain, from trials.parquet.

The numbers of docs/results/README.md's `paper_gpu/` section: success (locked, not fallen, not
diverged, traversed where the terrain has a feature), falls with where they happened (progress,
10/50/90%) and their largest roll, walk-offs before and after crossing (with when they left and
their heading drift), and the heading drift of fallen against standing trials.

Usage: python scripts/how_trials_ended.py RESULTS_DIR [--segments 3] [--terrain hill stairs]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from segwalk_mjx.report.report import load_results
from segwalk_mjx.report.stats import success_mask, wilson_interval
from segwalk_mjx.terrain.kinds import feature_end


def _q(values) -> str:
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    return "-" if not len(values) else "/".join(f"{v:.2f}" for v in np.percentile(values, [10, 50, 90]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir")
    ap.add_argument("--segments", type=int, nargs="+")
    ap.add_argument("--terrain", nargs="+")
    args = ap.parse_args(argv)
    df = load_results(args.dir, "how_trials_ended").trials.copy()
    df["succeeded"] = success_mask(df)
    print("values a/b/c are the 10th, 50th and 90th percentiles")
    for (n, terrain), d in df.groupby(["n_segments", "terrain"], sort=True):
        if (args.segments and n not in args.segments) or (args.terrain and terrain not in args.terrain):
            continue
        k, total = int(d["succeeded"].sum()), len(d)
        low, high = wilson_interval(k, total)
        fell, left, crossed = (d[c].fillna(False).to_numpy(bool) for c in ("fell", "left_terrain", "traversed"))
        drift = np.abs(d["heading_drift_rad"].to_numpy(float))
        has_feature = math.isfinite(feature_end(terrain))  # elsewhere there is nothing to cross
        print(f"{n} segments, {terrain}: success {k}/{total} [{100 * low:.1f}, {100 * high:.1f}]%")
        print(
            f"  fell {fell.sum()}: progress {_q(d['progress_m'][fell])} m, largest roll "
            f"{_q(d['roll_maxabs_rad'][fell])} rad, heading drift {_q(drift[fell])} rad"
            + (f"; fell after crossing {(fell & crossed).sum()}" if has_feature else "")
        )
        print(f"  did not fall: heading drift {_q(drift[~fell])} rad")
        for name, sel in (("before", left & ~crossed), ("after", left & crossed)):
            if sel.any():
                print(
                    f"  walked off the grid {name} crossing {sel.sum()}: at {_q(d['left_terrain_s'][sel])} s, "
                    f"progress {_q(d['progress_m'][sel])} m, heading drift {_q(drift[sel])} rad"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

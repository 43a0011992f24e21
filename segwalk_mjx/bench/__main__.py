"""``python -m segwalk_mjx.bench``: same as ``segwalk bench``."""

import argparse
import sys

from segwalk_mjx.bench.bench import BenchSettings, run_bench

QUICK = dict(
    segments=(3,), terrains=("flat",), batches=(4,), seconds=0.2, cpu_seconds=0.2, repeats=1, cpu_trials_per_core=1
)


def add_arguments(p: argparse.ArgumentParser):
    p.add_argument("--quick", action="store_true", help="tiny CPU configuration (CI), same table shape")
    p.add_argument("--segments", type=int, nargs="+")
    p.add_argument("--terrains", nargs="+")
    p.add_argument("--batches", type=int, nargs="+")
    p.add_argument("--seconds", type=float, help="simulated seconds per trial for (a), (b)")
    p.add_argument("--cpu-seconds", type=float, help="simulated seconds per trial for (c), (d)")
    p.add_argument("--iterations", type=int)
    p.add_argument("--ls-iterations", type=int)
    p.add_argument("--contact-cap", type=int, metavar="N", help="physics.contact_cap of the models (0: none)")
    p.add_argument("--jacobian", help="physics.jacobian of the models: auto (MuJoCo's rule), dense or sparse")
    p.add_argument("--flex-armature", type=float, metavar="KG_M2", help="physics.flex_armature of the models")
    p.add_argument("--skip-cpu", action="store_true", help="skip rows (c), (d)")
    p.add_argument("--skip-bare", action="store_true", help="skip rows (b)")
    p.add_argument("--skip-feet-only", action="store_true", help="skip the feet-only engine row")
    p.add_argument("--compile-cache", action="store_true", help="also time cold vs warm-cache compiles")
    p.add_argument("--end-to-end", metavar="SWEEP", help="also row (e): run this sweep file end to end")
    p.add_argument("--end-to-end-trials", type=int, metavar="N", help="trials per case for row (e)")
    p.add_argument("--end-to-end-out", metavar="DIR", help="keep row (e)'s results in DIR (must not exist)")
    p.add_argument("--out", default="bench_record.json", help="JSON record path")


def settings_from(args) -> BenchSettings:
    kw = dict(QUICK) if args.quick else {}
    names = (
        "segments",
        "terrains",
        "batches",
        "seconds",
        "cpu_seconds",
        "iterations",
        "ls_iterations",
        "contact_cap",
        "jacobian",
        "flex_armature",
    )
    for name in names:
        v = getattr(args, name)
        if v is not None:
            kw[name] = tuple(v) if isinstance(v, list) else v
    kw["skip_cpu"] = args.skip_cpu
    kw["skip_bare"] = args.skip_bare
    kw["skip_feet_only"] = args.skip_feet_only
    kw["compile_cache"] = args.compile_cache
    kw["end_to_end"] = args.end_to_end
    kw["end_to_end_trials"] = args.end_to_end_trials
    kw["end_to_end_out"] = args.end_to_end_out
    return BenchSettings(**kw)


def main(argv=None):
    p = argparse.ArgumentParser(prog="segwalk bench", description=__doc__)
    add_arguments(p)
    args = p.parse_args(argv)
    run_bench(settings_from(args), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

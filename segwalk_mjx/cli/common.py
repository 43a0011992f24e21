"""What every subcommand module shares: the ``Command`` record, argument types, runtime options.

Kept free of heavy imports (JAX, MJX, pandas): the parser is built from these for ``--help``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable


@dataclasses.dataclass(frozen=True)
class Command:
    """One subcommand: ``add_arguments(parser)`` declares its options, ``handler(args)`` runs it
    and returns the exit code."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    handler: Callable[[argparse.Namespace], int]


def print_error(msg: str):
    print(f"segwalk: error: {msg}", file=sys.stderr)


def print_warnings(warnings: list[str]):
    for w in warnings:
        print(f"segwalk: warning: {w}", file=sys.stderr)


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be >= 1")
    return value


def chunk_size_arg(text: str) -> int | str:
    """``--chunk-size``: an integer >= 1, or ``auto`` (planned from the device's free memory)."""
    return "auto" if text == "auto" else positive_int(text)


def id_list(text: str) -> list[int]:
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from None


def sweep_overrides(args) -> dict:
    """The sweep-size options given on the command line (``--trials``, ``--chunk-size``)."""
    out = {}
    if getattr(args, "trials", None) is not None:
        out["trials"] = args.trials
    if getattr(args, "chunk_size", None) is not None:
        out["chunk_size"] = args.chunk_size
    return out


def add_runtime_args(p: argparse.ArgumentParser, *, resume: bool = False):
    """``--device``, ``--cache-dir``, ``--no-cache``, ``--devices``, the CPU math switch, ``--no-progress``.

    Every default is None (or False for the flags) so that ``resume`` can tell an option given
    on its command line from one left to what the manifest recorded.
    """
    kept = " (default for resume: as the run recorded)" if resume else ""
    p.add_argument("--device", choices=("cpu", "gpu"), help=f"JAX platform (default: JAX's choice){kept}")
    p.add_argument(
        "--cache-dir",
        help="persistent JAX compilation cache (default $SEGWALK_CACHE_DIR or ~/.cache/segwalk_mjx/jax)" + kept,
    )
    p.add_argument("--no-cache", action="store_true", help="do not use the persistent compilation cache")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--devices",
        help="run whole chunks on this many local devices at once, one chunk per device: 'all' or a count "
        "(each chunk computes as it would on one device)" + kept,
    )
    math = p.add_mutually_exclusive_group()
    math.add_argument(
        "--native-cpu-math",
        dest="deterministic_cpu",
        action="store_false",
        default=None,
        help="let XLA use FMA on CPU (faster on some CPUs; results then depend on the chunk size)" + kept,
    )
    if resume:
        math.add_argument(
            "--deterministic-cpu-math",
            dest="deterministic_cpu",
            action="store_true",
            default=None,
            help="keep XLA's CPU code free of FMA, the default of `segwalk run`",
        )


def add_ray_arg(p):
    """``--ray [ADDRESS]`` on ``p`` (a parser or a mutually exclusive group)."""
    p.add_argument(
        "--ray",
        nargs="?",
        const="auto",
        metavar="ADDRESS",
        type=_ray_address,
        help="run the chunks on a Ray cluster (ADDRESS, or 'auto' / none: Ray's usual rules, a local cluster "
        "if none is found); see docs/CLUSTER.md",
    )


def _ray_address(text: str) -> str:
    if not text.strip():
        raise argparse.ArgumentTypeError("empty address; give HOST:PORT, ray://HOST:PORT or auto")
    return text.strip()


def runtime_options(args) -> dict:
    """The runtime settings given on the command line, as ``Runtime`` field -> value."""
    given = {}
    if args.device is not None:
        given["device"] = args.device
    if args.cache_dir is not None:
        given.update(cache_dir=args.cache_dir, use_cache=True)
    if args.no_cache:
        given.update(cache_dir=None, use_cache=False)
    if args.devices is not None:
        given["devices"] = args.devices
    if args.deterministic_cpu is not None:
        given["deterministic_cpu"] = args.deterministic_cpu
    return given


def print_result(res: dict):
    if res.get("status") == "complete":
        print(
            f"{res['path']}: complete; {res['trials']} trials, {res['diverged']} diverged, {res['fell']} fell, "
            f"{res.get('locked', 0)} phase-locked; "
            + (f"{res['contact_cap_hit']} at the contact cap; " if "contact_cap_hit" in res else "")
            + f"wall {res.get('wall_s', 0):.1f} s; "
            f"table {res['path']}/trials.parquet"
        )
    else:
        print(f"{res['path']}: {res.get('status')}")

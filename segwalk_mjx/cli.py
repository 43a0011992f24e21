"""``segwalk``: the command-line entry point (``segwalk = segwalk_mjx.cli:main``).

Subcommands are registered in :data:`COMMANDS`: each is a :class:`Command` with a function that
adds its arguments and a handler ``handler(args) -> exit code``. To add a subcommand, write
those two functions and append ``Command(...)`` to ``COMMANDS`` (or call :func:`register`); a
module that registers commands at import is listed in :data:`EXTENSION_MODULES` (loaded when
the parser is built, e.g. ``segwalk_mjx.commands`` with bench, render and report).

Exit codes: 0 success, 1 internal error, 2 user error (bad sweep file, bad directory, ...),
130 interrupted. Errors are one line each, without a traceback unless ``--debug`` is given.
Heavy modules (JAX, MJX) are imported inside the handlers, so ``--help`` and ``validate`` of a
bad file stay fast and nothing touches JAX before ``--device`` is applied.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
import traceback
from collections.abc import Callable


@dataclasses.dataclass(frozen=True)
class Command:
    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    handler: Callable[[argparse.Namespace], int]


def _err(msg: str):
    print(f"segwalk: error: {msg}", file=sys.stderr)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be >= 1")
    return value


def _id_list(text: str) -> list[int]:
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from None


def _overrides(args) -> dict:
    out = {}
    if getattr(args, "trials", None) is not None:
        out["trials"] = args.trials
    if getattr(args, "chunk_size", None) is not None:
        out["chunk_size"] = args.chunk_size
    return out


def _add_runtime_args(p: argparse.ArgumentParser):
    p.add_argument("--device", choices=("cpu", "gpu"), help="JAX platform (default: JAX's choice)")
    p.add_argument(
        "--cache-dir",
        help="persistent JAX compilation cache (default $SEGWALK_CACHE_DIR or ~/.cache/segwalk_mjx/jax)",
    )
    p.add_argument("--no-cache", action="store_true", help="do not use the persistent compilation cache")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--devices",
        help="shard every chunk's trials over the local devices: 'all' or a count (chunk_size must divide evenly)",
    )


def _add_ray_arg(p: argparse.ArgumentParser):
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


def _runtime(args, deterministic_cpu: bool | None = None):
    from segwalk_mjx.sweep.engine import Runtime

    kw = {}
    if deterministic_cpu is not None:
        kw["deterministic_cpu"] = deterministic_cpu
    return Runtime(
        device=args.device,
        cache_dir=args.cache_dir,
        use_cache=not args.no_cache,
        devices=args.devices,
        ray=getattr(args, "ray", None),
        **kw,
    )


def _print_result(res: dict):
    if res.get("status") == "complete":
        print(
            f"{res['path']}: complete; {res['trials']} trials, {res['diverged']} diverged, {res['fell']} fell, "
            f"{res.get('locked', 0)} phase-locked; wall {res.get('wall_s', 0):.1f} s; "
            f"table {res['path']}/trials.parquet"
        )
    else:
        print(f"{res['path']}: {res.get('status')}")


# ---- validate -----------------------------------------------------------------------------------
def _args_validate(p):
    p.add_argument("sweep", metavar="SWEEP.toml")
    p.add_argument("--trials", type=_positive_int, help="override trials per case")
    p.add_argument("--chunk-size", type=_positive_int, help="override the chunk size")
    p.add_argument(
        "--device", choices=("cpu", "gpu"), help="estimate the time on this device kind only (default: every recorded)"
    )


def _size_warnings(warnings: list[str]):
    for w in warnings:
        print(f"segwalk: warning: {w}", file=sys.stderr)


def cmd_validate(args) -> int:
    from segwalk_mjx.sweep import cost
    from segwalk_mjx.sweep.config import load_sweep

    sweep = load_sweep(args.sweep, **_overrides(args))
    lines, warnings = cost.report(sweep, args.device)
    print("\n".join([sweep.summary(), *lines]))
    _size_warnings(warnings)
    return 0


# ---- run ----------------------------------------------------------------------------------------
def _args_run(p):
    p.add_argument("sweep", metavar="SWEEP.toml")
    p.add_argument("--out", required=True, metavar="DIR", help="new results directory")
    p.add_argument("--trials", type=_positive_int, help="override trials per case")
    p.add_argument("--chunk-size", type=_positive_int, help="override the chunk size")
    _add_runtime_args(p)
    p.add_argument(
        "--native-cpu-math",
        action="store_true",
        help="let XLA use FMA on CPU (faster on some CPUs; results then depend on the chunk size)",
    )
    _add_ray_arg(p)
    p.add_argument("--nan-trials", type=_id_list, default=[], help=argparse.SUPPRESS)  # testing hook


def cmd_run(args) -> int:
    from pathlib import Path

    from segwalk_mjx.sweep import cost
    from segwalk_mjx.sweep.config import load_sweep
    from segwalk_mjx.sweep.engine import run_sweep

    overrides = _overrides(args)
    sweep = load_sweep(args.sweep, **overrides)
    _size_warnings(cost.report(sweep, args.device)[1])
    res = run_sweep(
        sweep,
        args.out,
        sweep_text=Path(args.sweep).read_text(encoding="utf-8"),
        sweep_file=args.sweep,
        overrides=overrides,
        runtime=_runtime(args, deterministic_cpu=not args.native_cpu_math),
        argv=["segwalk", *args._argv],
        progress=not args.no_progress,
        nan_trial_ids=args.nan_trials,
    )
    _print_result(res)
    return 0


# ---- resume -------------------------------------------------------------------------------------
def _args_resume(p):
    p.add_argument("dir", metavar="DIR")
    p.add_argument("--sweep", metavar="SWEEP.toml", help="check this sweep file against the stored sweep")
    _add_runtime_args(p)
    where = p.add_mutually_exclusive_group()
    _add_ray_arg(where)  # default: as the run was started (the manifest's runtime.ray)
    where.add_argument("--local", action="store_true", help="run in this process although the run used Ray")


def cmd_resume(args) -> int:
    from segwalk_mjx.sweep.engine import resume_sweep

    res = resume_sweep(
        args.dir,
        sweep_file=args.sweep,
        runtime=None if (args.device is None and args.cache_dir is None and not args.no_cache) else _runtime(args),
        argv=["segwalk", *args._argv],
        progress=not args.no_progress,
        use_ray=False if args.local else args.ray,
    )
    _print_result(res)
    return 0


# ---- status -------------------------------------------------------------------------------------
def _args_status(p):
    p.add_argument("dir", metavar="DIR")
    p.add_argument("--json", action="store_true", help="print the status as JSON")


def cmd_status(args) -> int:
    import json

    from segwalk_mjx.sweep.engine import format_status, status

    info = status(args.dir)
    print(json.dumps(info, indent=2) if args.json else format_status(info))
    return 0


# ---- model --------------------------------------------------------------------------------------
def _args_model(p):
    p.add_argument("--segments", type=int, required=True, metavar="N", help="number of segments [2, 32]")
    p.add_argument("--out", required=True, metavar="PATH.xml")


def cmd_model(args) -> int:
    from pathlib import Path

    from segwalk_mjx.model.builder import MAX_SEGMENTS, RobotConfig, model_xml
    from segwalk_mjx.sweep.config import UserError
    from segwalk_mjx.sweep.store import atomic_write_bytes

    if not 2 <= args.segments <= MAX_SEGMENTS:
        raise UserError(f"--segments={args.segments} outside allowed range: integers in [2, {MAX_SEGMENTS}]")
    xml = model_xml(RobotConfig(args.segments))
    out = Path(args.out)
    try:
        atomic_write_bytes(out, xml.encode())
    except OSError as exc:
        raise UserError(f"--out {out}: cannot write ({exc.strerror or exc})") from None
    print(f"wrote {out} ({args.segments} segments)")
    return 0


COMMANDS: list[Command] = [
    Command("validate", "check a sweep file and summarise its cases, trials and chunks", _args_validate, cmd_validate),
    Command("run", "run a sweep into a new results directory", _args_run, cmd_run),
    Command("resume", "continue an interrupted run", _args_resume, cmd_resume),
    Command("status", "progress of a results directory", _args_status, cmd_status),
    Command("model", "write the MJCF model of an N-segment robot", _args_model, cmd_model),
]


def register(command: Command) -> None:
    """Add (or replace) a subcommand."""
    COMMANDS[:] = [c for c in COMMANDS if c.name != command.name] + [command]


# Modules that register further subcommands when imported (``register(Command(...))``).
EXTENSION_MODULES = ["segwalk_mjx.commands"]
_loaded_extensions: set[str] = set()


def _load_extensions():
    import importlib

    for name in EXTENSION_MODULES:
        if name in _loaded_extensions:
            continue
        _loaded_extensions.add(name)
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                print(f"segwalk: warning: subcommands of {name} unavailable ({exc})", file=sys.stderr)
        except Exception as exc:  # a broken extension must not break the core commands
            print(f"segwalk: warning: subcommands of {name} unavailable ({type(exc).__name__}: {exc})", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    _load_extensions()
    parser = argparse.ArgumentParser(
        prog="segwalk", description="GPU-batched MuJoCo-MJX sweeps of a segmented multi-legged robot"
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for c in COMMANDS:
        p = sub.add_parser(c.name, help=c.help, description=c.help)
        # Also accepted after the subcommand; SUPPRESS keeps it from resetting a --debug given before.
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
        c.add_arguments(p)
        p.set_defaults(_handler=c.handler)
    return parser


def _stop_line(ctx: dict, signum: int) -> str:
    """The one line printed when a signal stops the command (no heavy imports: the watcher
    thread may call this while the main thread is halfway through importing JAX)."""
    import os

    from segwalk_mjx.signals import describe

    what = describe(signum)
    target = ctx.get("target")
    if ctx.get("command") in ("run", "resume") and target:
        if os.path.isfile(os.path.join(str(target), "manifest.json")):
            return f"segwalk: {what}; continue with `segwalk resume {target}`"
        if ctx["command"] == "run":
            return f"segwalk: {what} before any result was saved; start again with the same `segwalk run` command"
    return f"segwalk: {what}"


def _guess_context(argv: list[str]) -> dict:
    words = [a for a in argv if not a.startswith("-")]
    ctx = {"command": words[0] if words else None, "target": None}
    for i, a in enumerate(argv):
        if a == "--out" and i + 1 < len(argv):
            ctx["target"] = argv[i + 1]
        elif a.startswith("--out="):
            ctx["target"] = a[len("--out=") :]
    if ctx["command"] == "resume" and len(words) > 1:
        ctx["target"] = words[1]
    return ctx


def _run_command(argv: list[str], ctx: dict) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse usage errors exit 2 already
        return int(exc.code or 0)
    args._argv = argv
    ctx["command"] = args.command
    ctx["target"] = getattr(args, "out", None) or getattr(args, "dir", None)
    ctx["debug"] = args.debug
    from segwalk_mjx import signals
    from segwalk_mjx.sweep.config import SweepError, UserError

    signals.end_deferral()  # from here on a signal raises Interrupted, to be cleaned up after

    try:
        return int(args._handler(args) or 0)
    except SweepError as exc:
        source = getattr(args, "sweep", None) or getattr(args, "dir", "")
        _err(f"{source}: {len(exc.messages)} error{'s' if len(exc.messages) != 1 else ''}")
        for m in exc.messages:
            print(f"  {m}", file=sys.stderr)
        if args.debug:
            traceback.print_exc()
        return 2
    except UserError as exc:
        for m in exc.messages:
            _err(m)
        if args.debug:
            traceback.print_exc()
        return 2
    except KeyboardInterrupt:
        raise
    except Exception as exc:
        if signals.pending() is not None:  # e.g. an import the signal broke: report the signal
            raise signals.Interrupted(signals.pending()) from None
        if args.debug:
            traceback.print_exc()
        _err(f"internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)")
        return 1


def main(argv=None) -> int:
    """Run one subcommand; returns the exit code (130 after Ctrl-C, 143 after SIGTERM)."""
    import os
    import signal

    from segwalk_mjx import signals

    as_process = argv is None  # the console script / ``python -m``: may end the process early
    argv = list(sys.argv[1:] if argv is None else argv)
    ctx = _guess_context(argv)  # for a stop before argparse has run (imports take seconds)
    stopped = None
    # Deferred until the arguments are parsed: imports (seconds) are left by exiting at once.
    with signals.installed(message=lambda signum: _stop_line(ctx, signum), defer=True):
        try:
            code = _run_command(argv, ctx)
        except KeyboardInterrupt as exc:  # signals.Interrupted, or a plain one before install
            signals.acknowledge()
            stopped = getattr(exc, "signum", signal.SIGINT)
            if ctx.get("debug"):
                traceback.print_exc()
            signals.print_once(_stop_line(ctx, stopped))
            code = 128 + stopped
    if stopped is not None and as_process:
        # Do not wait for XLA work still in flight at interpreter exit; every file is already
        # complete or cleaned up on resume.
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == "__main__":
    # ``python -m segwalk_mjx.cli``: run the imported module's main, so that extensions
    # registering into ``segwalk_mjx.cli`` and this entry point share one COMMANDS table.
    from segwalk_mjx.cli import main as _main

    sys.exit(_main())

"""``segwalk``: the command-line entry point (``segwalk = segwalk_mjx.cli:main``).

The subcommands live in :mod:`segwalk_mjx.cli.sweep_commands` (validate, run, resume, status,
model) and :mod:`segwalk_mjx.cli.tools` (bench, render, report); :data:`COMMANDS` lists them.
Each is a :class:`Command` with a function that adds its arguments and a handler
``handler(args) -> exit code``; :func:`register` adds one more.

Exit codes: 0 success, 1 internal error, 2 user error (bad sweep file, bad directory, ...),
130 interrupted. Errors are one line each, without a traceback unless ``--debug`` is given.
Heavy modules (JAX, MJX) are imported inside the handlers, so ``--help`` and ``validate`` stay
fast and free of JAX (tests/test_cli_imports.py), and nothing touches JAX before ``--device``
is applied.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import traceback

from segwalk_mjx.cli.common import Command, print_error
from segwalk_mjx.cli.sweep_commands import SWEEP_COMMANDS
from segwalk_mjx.cli.tools import TOOL_COMMANDS

COMMANDS: list[Command] = [*SWEEP_COMMANDS, *TOOL_COMMANDS]


def register(command: Command) -> None:
    """Add (or replace) a subcommand."""
    COMMANDS[:] = [c for c in COMMANDS if c.name != command.name] + [command]


def build_parser() -> argparse.ArgumentParser:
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


EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, what a shell reports for a tool the pipe ended


def _drop_stdout():
    """Point stdout at /dev/null so the interpreter's final flush does not raise again."""
    import os

    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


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
    from segwalk_mjx.errors import ChunkError, SweepError, UserError

    signals.end_deferral()  # from here on a signal raises Interrupted, to be cleaned up after

    try:
        return int(args._handler(args) or 0)
    except SweepError as exc:
        source = getattr(args, "sweep", None) or getattr(args, "dir", "")
        print_error(f"{source}: {len(exc.messages)} error{'s' if len(exc.messages) != 1 else ''}")
        for m in exc.messages:
            print(f"  {m}", file=sys.stderr)
        if args.debug:
            traceback.print_exc()
        return 2
    except UserError as exc:
        for m in exc.messages:
            print_error(m)
        if args.debug:
            traceback.print_exc()
        return 2
    except ChunkError as exc:  # a run that cannot go on; resume retries the chunk
        print_error(str(exc))
        if args.debug:
            traceback.print_exc()
        return 1
    except KeyboardInterrupt:
        raise
    except BrokenPipeError:  # the reader went away (`segwalk validate ... | head`): stop quietly
        _drop_stdout()
        return EXIT_BROKEN_PIPE
    except Exception as exc:
        if signals.pending() is not None:  # e.g. an import the signal broke: report the signal
            raise signals.Interrupted(signals.pending()) from None
        if args.debug:
            traceback.print_exc()
        print_error(f"internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)")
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

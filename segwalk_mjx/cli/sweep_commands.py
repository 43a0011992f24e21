"""Subcommands of a sweep's life: ``validate``, ``run``, ``resume``, ``status``, ``model``.

Every heavy import sits inside a handler: ``validate`` stays free of JAX and MJX, and nothing
touches JAX before ``--device`` is applied.
"""

from __future__ import annotations

import argparse
import sys

from segwalk_mjx.cli.common import (
    Command,
    add_ray_arg,
    add_runtime_args,
    chunk_size_arg,
    id_list,
    positive_int,
    print_result,
    print_warnings,
    runtime_options,
    sweep_overrides,
)
from segwalk_mjx.errors import UserError


def _load_sized(args):
    """(sweep, overrides, note) of ``validate`` and ``run``: the file with ``--trials`` and
    ``--chunk-size`` applied, and a chunk size planned when ``--trials`` leaves the file's too big."""
    from segwalk_mjx.sweep.chunk_plan import sized_for_fewer_trials
    from segwalk_mjx.sweep.config import load_sweep

    overrides = sweep_overrides(args)
    return sized_for_fewer_trials(load_sweep(args.sweep, **overrides), overrides)


# ---- validate -----------------------------------------------------------------------------------
def _args_validate(p):
    p.add_argument("sweep", metavar="SWEEP.toml")
    p.add_argument("--trials", type=positive_int, help="override trials per case")
    p.add_argument("--chunk-size", type=chunk_size_arg, help="override the chunk size (an integer, or 'auto')")
    p.add_argument(
        "--device", choices=("cpu", "gpu"), help="estimate the time on this device kind only (default: every recorded)"
    )


def cmd_validate(args) -> int:
    from segwalk_mjx.sweep import cost

    sweep, _, note = _load_sized(args)
    lines, warnings = cost.report(sweep, args.device)
    print("\n".join([sweep.summary(), *lines, *([f"  note: {note}"] if note else [])]))
    print_warnings(warnings)
    return 0


# ---- run ----------------------------------------------------------------------------------------
def _args_run(p):
    p.add_argument("sweep", metavar="SWEEP.toml")
    p.add_argument("--out", required=True, metavar="DIR", help="new results directory")
    p.add_argument("--trials", type=positive_int, help="override trials per case")
    p.add_argument("--chunk-size", type=chunk_size_arg, help="override the chunk size (an integer, or 'auto')")
    add_runtime_args(p)
    add_ray_arg(p)
    p.add_argument("--nan-trials", type=id_list, default=[], help=argparse.SUPPRESS)  # testing hook


def cmd_run(args) -> int:
    from pathlib import Path

    from segwalk_mjx.sweep import cost
    from segwalk_mjx.sweep.engine import run_sweep
    from segwalk_mjx.sweep.runtime import Runtime

    sweep, overrides, note = _load_sized(args)
    if note:
        print(f"segwalk: note: {note}", file=sys.stderr)
    print_warnings(cost.report(sweep, args.device)[1])
    res = run_sweep(
        sweep,
        args.out,
        sweep_text=Path(args.sweep).read_text(encoding="utf-8"),
        sweep_file=args.sweep,
        overrides=overrides,
        runtime=Runtime(**runtime_options(args), ray=args.ray),
        argv=["segwalk", *args._argv],
        progress=not args.no_progress,
        nan_trial_ids=args.nan_trials,
    )
    print_result(res)
    return 0


# ---- resume -------------------------------------------------------------------------------------
def _args_resume(p):
    p.add_argument("dir", metavar="DIR")
    p.add_argument("--sweep", metavar="SWEEP.toml", help="check this sweep file against the stored sweep")
    add_runtime_args(p, resume=True)
    p.add_argument(
        "--segments",
        type=int,
        nargs="+",
        metavar="N",
        help="run only the pending chunks of robots of these lengths this session (the run stays partial)",
    )
    where = p.add_mutually_exclusive_group()
    add_ray_arg(where)  # default: as the run was started (the manifest's runtime.ray)
    where.add_argument("--local", action="store_true", help="run in this process although the run used Ray")


def cmd_resume(args) -> int:
    from segwalk_mjx.sweep.engine import resume_sweep

    res = resume_sweep(
        args.dir,
        sweep_file=args.sweep,
        runtime_overrides=runtime_options(args),  # the rest as the manifest recorded
        argv=["segwalk", *args._argv],
        progress=not args.no_progress,
        use_ray=False if args.local else args.ray,
        segments=args.segments,
    )
    print_result(res)
    return 0


# ---- status -------------------------------------------------------------------------------------
def _args_status(p):
    p.add_argument("dir", metavar="DIR")
    p.add_argument("--json", action="store_true", help="print the status as JSON")


def cmd_status(args) -> int:
    import json

    from segwalk_mjx.sweep.checks import format_status, status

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


SWEEP_COMMANDS = [
    Command("validate", "check a sweep file and summarise its cases, trials and chunks", _args_validate, cmd_validate),
    Command("run", "run a sweep into a new results directory", _args_run, cmd_run),
    Command(
        "resume",
        "continue an interrupted run, with the runtime settings it recorded unless given here",
        _args_resume,
        cmd_resume,
    ),
    Command("status", "progress of a results directory", _args_status, cmd_status),
    Command("model", "write the MJCF model of an N-segment robot", _args_model, cmd_model),
]

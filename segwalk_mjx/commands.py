"""Subcommands ``bench``, ``render`` and ``report``, registered into ``segwalk_mjx.cli``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib

from segwalk_mjx.cli import Command, register
from segwalk_mjx.sweep.config import UserError  # the CLI prints it as one line and exits 2


# ---- bench --------------------------------------------------------------------------------------
def _args_bench(p: argparse.ArgumentParser):
    from segwalk_mjx.bench.__main__ import add_arguments

    add_arguments(p)


def cmd_bench(args) -> int:
    from segwalk_mjx.bench.__main__ import settings_from
    from segwalk_mjx.bench.bench import run_bench

    run_bench(settings_from(args), args.out)
    print(f"record written to {args.out}")
    return 0


# ---- render -------------------------------------------------------------------------------------
def _args_render(p: argparse.ArgumentParser):
    p.add_argument(
        "results_dir", nargs="?", help="a sweep results directory (omit to render from --segments/--terrain)"
    )
    p.add_argument("--trial", type=int, default=0, help="trial_id to re-simulate")
    p.add_argument("--out", required=True, help="video file, .mp4 or .gif")
    p.add_argument("--segments", type=int, default=3, help="without a results dir: robot length")
    p.add_argument("--terrain", default="flat", help="without a results dir: floating|flat|rough|hill|stairs")
    p.add_argument("--seed", type=int, default=0, help="without a results dir: root seed")
    p.add_argument("--seconds", type=float, default=6.0, help="simulated seconds to render")
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--height", type=int, default=360)
    p.add_argument("--frame-every", type=int, default=1, help="keep every k-th 25 Hz frame")


def _trial_from_results(results_dir: str, trial_id: int):
    """(n_segments, terrain, seed, params, physics) of one trial of a results directory."""
    import pandas as pd

    from segwalk_mjx.control.params import PARAM_NAMES, ControllerParams
    from segwalk_mjx.model.builder import PhysicsConfig

    root = pathlib.Path(results_dir)
    table = root / "trials.parquet"
    if not table.exists():
        chunks = sorted((root / "chunks").glob("*.parquet"))
        if not chunks:
            raise UserError(f"{results_dir}: no trials.parquet and no finished chunks: run or resume the sweep first")
        df = pd.concat([pd.read_parquet(c) for c in chunks])
    else:
        df = pd.read_parquet(table)
    rows = df[df["trial_id"] == trial_id]
    if rows.empty:
        raise UserError(
            f"--trial {trial_id} not in {results_dir} (trial_id ranges {df.trial_id.min()}..{df.trial_id.max()})"
        )
    row = rows.iloc[0]
    params = ControllerParams(*[float(row[k]) if k in row else getattr(ControllerParams(), k) for k in PARAM_NAMES])
    physics = PhysicsConfig()
    manifest = root / "manifest.json"
    if manifest.exists():
        sweep = json.loads(manifest.read_text()).get("sweep", {})
        known = {f.name for f in dataclasses.fields(PhysicsConfig)}
        physics = PhysicsConfig(**{k: v for k, v in sweep.get("physics", {}).items() if k in known})
    return int(row["n_segments"]), str(row["terrain"]), int(row["seed"]), params, physics


def cmd_render(args) -> int:
    from segwalk_mjx.report import render  # sets the offscreen GL backend before mujoco loads
    from segwalk_mjx.terrain.generators import TERRAIN_NAMES

    if not str(args.out).lower().endswith((".mp4", ".gif")):
        raise UserError(f"--out {args.out}: must end in .mp4 or .gif")
    if args.results_dir:
        n, terrain_name, seed, params, physics = _trial_from_results(args.results_dir, args.trial)
    else:
        if args.terrain not in TERRAIN_NAMES:
            raise UserError(f"--terrain {args.terrain!r} not in {TERRAIN_NAMES}")
        if not 2 <= args.segments <= 32:
            raise UserError(f"--segments {args.segments} outside [2, 32]")
        n, terrain_name, seed, params, physics = args.segments, args.terrain, args.seed, None, None
    if not 0 < args.seconds <= 120:
        raise UserError(f"--seconds {args.seconds} outside (0, 120]")
    path = render.render_trial(
        n,
        terrain_name,
        seed,
        args.trial,
        args.seconds,
        args.out,
        params=params,
        physics=physics,
        width=args.width,
        height=args.height,
        frame_every=args.frame_every,
    )
    size_kb = path.stat().st_size / 1e3
    print(f"wrote {path} ({size_kb:.0f} kB): {n} segments, {terrain_name}, seed {seed}, trial {args.trial}")
    return 0


# ---- report -------------------------------------------------------------------------------------
def _args_report(p: argparse.ArgumentParser):
    p.add_argument("results_dir", help="a finished sweep results directory")


def cmd_report(args) -> int:
    root = pathlib.Path(args.results_dir)
    if not (root / "trials.parquet").exists():
        raise UserError(f"{root}: no trials.parquet; finish the sweep first (segwalk resume {root})")
    from segwalk_mjx.report.report import write_report

    path = write_report(root)
    print(f"wrote {path}")
    return 0


register(Command("bench", "throughput of the engine vs bare mjx.step vs CPU MuJoCo", _args_bench, cmd_bench))
register(Command("render", "re-simulate one trial and render it to .mp4/.gif", _args_render, cmd_render))
register(Command("report", "figures and report.md of a results directory", _args_report, cmd_report))

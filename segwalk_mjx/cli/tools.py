"""Subcommands on top of the sweeps: ``bench``, ``render`` and ``report`` (heavy imports inside)."""

from __future__ import annotations

import argparse
import pathlib

from segwalk_mjx.cli.common import Command
from segwalk_mjx.errors import UserError  # the CLI prints it as one line and exits 2


# ---- bench --------------------------------------------------------------------------------------
def _args_bench(p: argparse.ArgumentParser):
    from segwalk_mjx.bench.__main__ import add_arguments

    add_arguments(p)


def cmd_bench(args) -> int:
    from segwalk_mjx.bench.__main__ import settings_from
    from segwalk_mjx.bench.bench import check_settings, run_bench

    settings = settings_from(args)
    try:  # before anything compiles (run_bench checks again, for callers other than the CLI)
        check_settings(settings)
    except (ValueError, FileExistsError) as exc:
        raise UserError(f"bench: {exc}") from None
    run_bench(settings, args.out)
    print(f"record written to {args.out}")
    return 0


# ---- render -------------------------------------------------------------------------------------
MAX_TRIAL_ID = 2**32 - 1  # trial keys fold in a uint32


def _check_output_file(option: str, out) -> None:
    """UserError unless ``out`` can be created: checked before any simulation."""
    import os

    path = pathlib.Path(out)
    if path.is_dir():
        raise UserError(f"{option} {out}: is a directory; give a file name")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise UserError(f"{option} {out}: cannot create it, {parent} is a file")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise UserError(f"{option} {out}: cannot write there ({parent} is not writable)")


def _args_render(p: argparse.ArgumentParser):
    p.add_argument(
        "results_dir", nargs="?", help="a sweep results directory (omit to render from --segments/--terrain)"
    )
    p.add_argument("--trial", type=int, default=0, help=f"trial_id to re-simulate, in [0, {MAX_TRIAL_ID}]")
    p.add_argument("--out", help="video file, .mp4 or .gif")
    p.add_argument(
        "--trajectory-out",
        metavar="PATH.npz",
        help="with a results dir: also (or instead of a video) write the re-simulated time series, "
        "the fields of the run's timeseries/ files at every sample",
    )
    p.add_argument("--segments", type=int, default=3, help="without a results dir: robot length")
    p.add_argument("--terrain", default="flat", help="without a results dir: floating|flat|rough|hill|stairs")
    p.add_argument("--seed", type=int, default=0, help="without a results dir: root seed")
    p.add_argument("--seconds", type=float, default=6.0, help="simulated seconds to render (at most the trial's)")
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--height", type=int, default=360)
    p.add_argument("--frame-every", type=int, default=1, help="keep every k-th observation sample as a frame")


def _check_render_args(args) -> None:
    """UserError for any bad option, before anything is simulated."""
    if args.out is None and args.trajectory_out is None:
        raise UserError("give --out FILE.mp4|.gif (a video) or, with a results dir, --trajectory-out FILE.npz")
    if args.out is not None:
        if not str(args.out).lower().endswith((".mp4", ".gif")):
            raise UserError(f"--out {args.out}: must end in .mp4 or .gif")
        _check_output_file("--out", args.out)
    if args.trajectory_out is not None:
        if not args.results_dir:
            raise UserError("--trajectory-out needs a results directory (the trial to re-simulate)")
        if not str(args.trajectory_out).lower().endswith(".npz"):
            raise UserError(f"--trajectory-out {args.trajectory_out}: must end in .npz")
        _check_output_file("--trajectory-out", args.trajectory_out)
    if not 0 <= args.trial <= MAX_TRIAL_ID:
        raise UserError(f"--trial {args.trial} outside allowed range: integers in [0, {MAX_TRIAL_ID}]")
    for name, lo in (("width", 16), ("height", 16), ("frame_every", 1)):
        if getattr(args, name) < lo:
            raise UserError(f"--{name.replace('_', '-')}={getattr(args, name)} outside allowed range: integers >= {lo}")
    if not 0 < args.seconds <= 120:
        raise UserError(f"--seconds {args.seconds} outside (0, 120]")


def cmd_render(args) -> int:
    from segwalk_mjx.report import render  # sets the offscreen GL backend before mujoco loads
    from segwalk_mjx.terrain.kinds import TERRAIN_NAMES

    _check_render_args(args)
    if args.results_dir:
        from segwalk_mjx.sweep.replay import resimulate, stored_trial
        from segwalk_mjx.sweep.runtime import configure_runtime, recorded_runtime
        from segwalk_mjx.sweep.store import atomic_write_npz

        trial = stored_trial(args.results_dir, args.trial)
        configure_runtime(recorded_runtime(trial.manifest))  # the run's device and XLA flags
        sim, obs, heights = resimulate(trial, args.seconds)
        n, terrain_name, seed = trial.case.n_segments, trial.case.terrain, trial.sweep.seed
        if args.trajectory_out is not None:
            atomic_write_npz(pathlib.Path(args.trajectory_out), {**obs, "trial_id": trial.trial_id, "heights": heights})
            print(f"wrote {args.trajectory_out}: trial {trial.trial_id}, {len(obs['time'])} samples")
        if args.out is None:
            return 0
    else:
        if args.terrain not in TERRAIN_NAMES:
            raise UserError(f"--terrain {args.terrain!r} not in {TERRAIN_NAMES}")
        if not 2 <= args.segments <= 32:
            raise UserError(f"--segments {args.segments} outside [2, 32]")
        if not 0 <= args.seed <= MAX_TRIAL_ID:
            raise UserError(f"--seed {args.seed} outside allowed range: integers in [0, {MAX_TRIAL_ID}]")
        n, terrain_name, seed = args.segments, args.terrain, args.seed
        sim, obs, heights = render.simulate_for_video(n, terrain_name, seed, args.trial, args.seconds)
    frames = render.render_frames(sim, obs["qpos"][:: args.frame_every], heights, args.width, args.height)
    path = render.write_video(frames, args.out, 1.0 / (sim.cfg.sample_dt * args.frame_every))
    size_kb = path.stat().st_size / 1e3
    print(f"wrote {path} ({size_kb:.0f} kB): {n} segments, {terrain_name}, seed {seed}, trial {args.trial}")
    return 0


# ---- report -------------------------------------------------------------------------------------
def _args_report(p: argparse.ArgumentParser):
    p.add_argument("results_dir", help="a finished sweep results directory")
    p.add_argument(
        "--partial",
        action="store_true",
        help="report an unfinished sweep from the chunks done so far (the report says it is partial)",
    )


def cmd_report(args) -> int:
    from segwalk_mjx.sweep.store import ResultsDir, check_file

    root = pathlib.Path(args.results_dir)
    store = ResultsDir(root)
    if not root.is_dir():
        raise UserError(f"report: {root} is not a directory; give a results directory of `segwalk run`")
    if not store.has_manifest():
        if not store.trials_path.is_file():
            raise UserError(
                f"report: {root} holds no manifest.json and no trials.parquet: not a segwalk results directory "
                f"(`segwalk run SWEEP.toml --out {root}` makes one)"
            )
        why = check_file(store.trials_path, None, deep=True)
        damaged = {} if why is None else {store.relative(store.trials_path): why}
        if damaged:  # without a manifest nothing can rebuild it
            raise UserError(f"report: {store.trials_path}: {why}")
    else:
        manifest = store.read_manifest()
        partial = manifest.get("status") != "complete"
        if partial and not args.partial:
            raise UserError(
                f"report: the sweep in {root} is not finished; continue it with `segwalk resume {root}`, "
                "or report the chunks done so far with `segwalk report --partial`"
            )
        damaged = _damaged_for_report(store, manifest, partial)
    if damaged:
        raise UserError(
            [f"report: {store.path / rel}: {why}" for rel, why in damaged.items()]
            + [f"report: `segwalk resume {root}` re-runs or rebuilds the damaged files"]
        )
    store.check_writable("report")
    from segwalk_mjx.report.report import write_report

    path = write_report(root)
    print(f"wrote {path}")
    return 0


def _damaged_for_report(store, manifest: dict, partial: bool = False) -> dict[str, str]:
    """Damaged files among those the report reads: the table (of an unfinished sweep, the chunk
    tables it is read from), the Phasers, the time series."""
    check = store.check_done(deep=True)
    damaged = {rel: why for rel, why in check.damaged.items() if partial or not rel.startswith("chunks/")}
    why = None if partial else store.check_table(manifest, deep=True)
    if why is not None:
        damaged[store.relative(store.trials_path)] = why
    for case_id in store.phaser_case_ids():
        rel = store.relative(store.phaser_path(case_id))
        why = rel not in damaged and store.check_phaser(case_id)
        if why:
            damaged[rel] = why
    return damaged


# ---- compare ------------------------------------------------------------------------------------
def _args_compare(p: argparse.ArgumentParser):
    p.add_argument("results_a", help="finished results directory A (e.g. the shipped settings)")
    p.add_argument("results_b", help="finished results directory B (e.g. a candidate setting)")
    p.add_argument("--out", metavar="FILE.md", help="also write the comparison there")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")


def cmd_compare(args) -> int:
    from segwalk_mjx.metrics.defaults import DEFAULT_CALIBRATION_TRIALS
    from segwalk_mjx.report.compare import compare_tables, format_comparison
    from segwalk_mjx.report.results import load_results

    tables, calibration, offsets = [], [], []
    for root in (args.results_a, args.results_b):
        results = load_results(root, command="compare")
        if results.partial or results.manifest.get("status") != "complete":
            raise UserError(f"compare: the sweep in {root} is not finished; continue it with `segwalk resume {root}`")
        tables.append(results.trials)
        stored = results.manifest.get("sweep") or {}  # the resolved sweep file of the run
        calibration.append(int((stored.get("metrics") or {}).get("calibration_trials", DEFAULT_CALIBRATION_TRIALS)))
        offsets.append(int((stored.get("sweep") or {}).get("random_offset", 0)))
    rows, notes = compare_tables(
        *tables, seed=args.seed, calibration_trials=tuple(calibration), random_offsets=tuple(offsets)
    )
    if rows.empty:
        raise UserError(
            f"compare: {args.results_a} and {args.results_b} share no case (robot length, terrain, parameters)"
        )
    text = format_comparison(rows, notes, str(args.results_a), str(args.results_b))
    if args.out:
        _check_output_file("--out", args.out)
        pathlib.Path(args.out).write_text(text)
    print(text, end="")
    return 0


TOOL_COMMANDS = [
    Command("bench", "throughput of the engine vs bare mjx.step vs CPU MuJoCo", _args_bench, cmd_bench),
    Command("render", "re-simulate one trial and render it to .mp4/.gif", _args_render, cmd_render),
    Command("report", "figures and report.md of a results directory", _args_report, cmd_report),
    Command(
        "compare",
        "do two sweeps agree? per case success and medians with 95 percent intervals",
        _args_compare,
        cmd_compare,
    ),
]

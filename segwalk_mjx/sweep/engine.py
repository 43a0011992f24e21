"""Running a sweep: simulators per segment count, fixed-size chunks, calibration, results.

Flow of :func:`run_sweep` (``segwalk run``) and :func:`resume_sweep` (``segwalk resume``):

1. The results directory is checked (another sweep there, an unfinished run of this one, not
   writable: one-line ``UserError``), locked, and ``manifest.json`` is written with status
   ``running``.
2. Per segment count (one ``Simulator`` each, created once per process and cached by its
   ``SimConfig`` and sub-batch size), the pending chunks run in the order of ``Sweep.chunks()``.
   On GPU every rollout has exactly ``chunk_size`` trials (a short chunk is padded by repeating
   its last trial and the padding dropped), so each simulator compiles once; on CPU a chunk
   runs as sub-batches of ``batch_block`` trials (``batch_blocks``), one compilation for any
   chunk size.
3. Phase calibration: a case's Phaser is fitted (``fit_phaser_from_obs``) on the observations of
   its first min(calibration_trials, trials) trials, which the chunk layout puts first in the
   group (see ``config``), so they are simulated as part of ordinary chunks and not twice. The
   Phaser is saved to ``phasers/`` before any row that uses it; resume reloads it. If those
   trials' chunks were finished but the Phaser file is gone, the calibration trials are rerun
   as a dedicated batch. A failed fit (too little data) leaves the phase metrics NaN for that
   case (``phase_ok = False``) and the run goes on; a warning is logged once.
4. Per chunk: ``Sweep.trial_keys(ids)``, per-trial parameters, terrain codes ->
   ``rollout`` -> ``summarize_batch`` per case -> rows, written atomically to ``chunks/``, kept time series to
   ``timeseries/``, then one ledger line (fsync). On an accelerator the summary and writes of
   chunk k run in a worker thread while chunk k+1 simulates, and chunk k+2 is queued on the
   device behind it (host metrics cost about 10 ms per 3-segment trial, a sizeable share of a GPU
   chunk); on CPU they run inline (``SEGWALK_OVERLAP=0|1`` overrides). A kill loses at most the
   chunks in flight: the one simulating (plus, with overlap, the one queued and the one being
   written; with ``chunk_size`` smaller than the calibration block, the chunks holding a case's
   block, which wait for its Phaser).
5. At the end ``trials.parquet`` (all rows sorted by trial_id) and the completed manifest.

With ``Runtime.ray`` (``--ray``) steps 2-4 run on a Ray cluster's workers (``ray_backend``); this
process still writes every file, in the same formats.

Resume first checks every file it will rely on (:func:`check_results`: sizes and sha256 from
the ledger, Phasers parsed) and simulates again the chunks of damaged ones, so a damaged
directory never needs a human to delete files. A signal stops a run at any moment: the session
is recorded as interrupted (``segwalk_mjx.signals`` does it even while the main thread is inside
XLA) and the directory resumes.

Determinism: per-trial results depend on (seed, trial_id, parameters) and on what the manifest's
``results_depend_on`` records (platform, device kind, XLA flags, sub-batch sizes, versions).
On CPU every trial runs through one program compiled for ``batch_block`` trials, so chunk size
and batch position do not matter: bit-identical tables (README, "Reproducibility"). On x86 CPUs,
XLA's vectorised code also rounds differently in SIMD lanes and remainder loops when FMA is
available (and chaotic contact dynamics amplify a 1-ulp difference within a second), so
:func:`configure_runtime` adds ``--xla_cpu_max_isa=AVX`` (no FMA) to ``XLA_FLAGS`` by default;
``deterministic_cpu=False`` (``--native-cpu-math``) turns it off. ``resume`` keeps both.

Here: the lifecycle (steps 1 and 5, resume's repairs). ``runtime``: Runtime, simulators, provenance;
``runner``: the chunk runner ``_Run`` (steps 2-4); ``checks``: :func:`check_results`, ``segwalk status``,
:func:`prepare_run_dir`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from segwalk_mjx.sweep.checks import _copy_restorable, _repair_text, check_results, diff_resolved, prepare_run_dir
from segwalk_mjx.sweep.chunk_plan import overlap_enabled, plan_auto_chunks, with_stored_chunk_size
from segwalk_mjx.sweep.config import Sweep, SweepError, UserError, load_sweep, sweep_from_dict, sweep_hash
from segwalk_mjx.sweep.runner import _Run
from segwalk_mjx.sweep.runtime import (
    Runtime,
    _configure_session,
    _stderr,
    batch_blocks,
    code_change_warning,
    git_info,
    package_versions,
    recorded_runtime,
    results_depend_on,
    runtime_record,
    time_blocks,
)
from segwalk_mjx.sweep.store import (
    SWEEP_COPY,
    ResultsDir,
    atomic_write_bytes,
    atomic_write_parquet,
    check_file,
    now_iso,
    recorded_session,
)


def _finalize(sweep: Sweep, store: ResultsDir):
    import pandas as pd

    frames = []
    for c in sweep.chunks():
        path = store.chunk_path(c.chunk_id)
        try:
            frames.append(pd.read_parquet(path))
        except Exception as exc:  # damaged since it was checked: the next resume re-runs it
            raise UserError(
                f"{path} became unreadable during the run ({type(exc).__name__}); "
                f"`segwalk resume {store.path}` re-runs its chunk"
            ) from None
    df = pd.concat(frames, ignore_index=True).sort_values("trial_id", kind="stable").reset_index(drop=True)
    ids = df["trial_id"].to_numpy()
    if len(ids) != sweep.n_trials or not np.array_equal(ids, np.arange(sweep.n_trials)):
        raise RuntimeError(
            f"results in {store.path} are inconsistent: {len(ids)} rows for {sweep.n_trials} trials "
            f"({len(ids) - len(np.unique(ids))} duplicate trial ids)"
        )
    record = atomic_write_parquet(store.trials_path, df)
    return df, record


def _clean_temp_files(store: ResultsDir):
    for d in (store.path, store.chunks_dir, store.phasers_dir, store.timeseries_dir):
        if d.is_dir():
            for p in d.glob(".*.tmp*"):
                with contextlib.suppress(OSError):
                    p.unlink()


def _counts(sweep: Sweep) -> dict:
    return {
        "cases": len(sweep.cases),
        "trials": sweep.n_trials,
        "chunks": sweep.n_chunks(),
        "groups": sweep.groups(),
        "chunk_size": sweep.chunk_size,
    }


def _execute(
    sweep: Sweep, store: ResultsDir, manifest: dict, *, nan_trial_ids, progress, log, rerun=(), segments=None
) -> dict:
    """Run the pending chunks (only those of robots of ``segments`` segments, if given) and, once
    every chunk is done, write ``trials.parquet`` and complete the manifest."""
    session = manifest["sessions"][-1]
    t0 = time.time()
    session["overlap"] = overlap = overlap_enabled(session.get("platform"))

    with recorded_session(session, store, manifest, t0):
        run_class = _Run
        if session.get("ray"):
            from segwalk_mjx.sweep.ray_backend import RayRun as run_class
        run = run_class(
            sweep,
            store,
            manifest,
            nan_trial_ids=nan_trial_ids,
            progress=progress,
            log=log,
            overlap=overlap,
            rerun=rerun,
            segments=segments,
        )
        run.run()
        # Only a --segments session can end with chunks left (files are checked only then).
        left = sweep.n_chunks() - len(store.done_chunks()) if segments is not None else 0
        if left:
            session.update(end_time=now_iso(), wall_s=round(time.time() - t0, 3), status="partial")
            manifest["status"] = "partial"
            store.write_manifest(manifest)
            log(f"ran the chunks of {_listed(segments)} segments; {left} chunks left: `segwalk resume {store.path}`")
            return {"status": "partial", "path": str(store.path), "chunks_left": left}
        df, table_record = _finalize(sweep, store)
        # Count failed phasers of cases finished in earlier sessions too.
        for case in sweep.cases:
            if case.case_id not in run.phasers:
                run.load_phaser(case.case_id)
        failed = sorted(run.failed_cases)
        results = {
            "trials": int(len(df)),
            "diverged": int(df["diverged"].sum()),
            "fell": int(df["fell"].sum()),
            "locked": int(np.isfinite(df["lock_time_periods"]).sum()),
            **({"contact_cap_hit": int(df["contact_cap_hit"].sum())} if "contact_cap_hit" in df else {}),
            "phase_failed_cases": len(failed),
            "table": table_record,  # size and sha256 of trials.parquet, checked when it is read
        }
        session.update(end_time=now_iso(), wall_s=round(time.time() - t0, 3), status="complete")
        manifest.update(
            status="complete",
            end_time=now_iso(),
            wall_s=round(sum(s.get("wall_s", 0.0) for s in manifest["sessions"]), 3),
            results=results,
        )
        store.write_manifest(manifest)
    if results["diverged"]:
        log(f"{results['diverged']} of {results['trials']} trials diverged (flagged in trials.parquet)")
    if failed:
        log(f"Phaser fit failed for {len(failed)} of {len(sweep.cases)} cases; their phase metrics are NaN")
    return {"status": "complete", "path": str(store.path), **results, "wall_s": manifest["wall_s"]}


def _new_session(argv, runtime_info) -> dict:
    return {
        "start_time": now_iso(),
        "start_epoch": round(time.time(), 3),  # for status's rate
        "argv": list(argv or sys.argv),
        "pid": os.getpid(),
        **(runtime_info or {}),
    }


def run_sweep(
    sweep: Sweep,
    out,
    *,
    sweep_text: str | None = None,
    sweep_file: str | None = None,
    overrides: dict | None = None,
    runtime: Runtime | None = None,
    argv=None,
    progress: bool = True,
    nan_trial_ids=(),
    log=None,
) -> dict:
    """Run ``sweep`` into the new results directory ``out`` (see the module docstring).

    ``nan_trial_ids`` (testing hook): these trials start with NaN velocities and must come out
    flagged as diverged.
    """
    log = log or _stderr
    prepared = prepare_run_dir(sweep, out)
    if isinstance(prepared, dict):
        log(f"{prepared['path']} already holds the complete results of this sweep; nothing to do")
        return prepared
    store = prepared
    runtime = runtime or Runtime()
    info = _configure_session(runtime, sweep, log)  # before creating anything: a missing GPU leaves no trace
    sweep, overrides = plan_auto_chunks(sweep, info, overrides, log)
    info["batch_block"] = batch_blocks(sweep, info.get("platform"))
    info["time_block"] = time_blocks(sweep)
    info["runtime_settings"] = runtime_record(runtime, info)
    store.create()
    store.lock()
    try:
        manifest = start_results_dir(
            sweep,
            store,
            sweep_text=sweep_text,
            sweep_file=sweep_file,
            overrides=overrides,
            argv=argv,
            runtime_info=info,
            deterministic_cpu=runtime.deterministic_cpu,
            nan_trial_ids=nan_trial_ids,
        )
        return _execute(sweep, store, manifest, nan_trial_ids=nan_trial_ids, progress=progress, log=log)
    finally:
        store.unlock()


def start_results_dir(
    sweep: Sweep,
    store: ResultsDir,
    *,
    sweep_text: str | None = None,
    sweep_file: str | None = None,
    overrides: dict | None = None,
    argv=None,
    runtime_info: dict | None = None,
    deterministic_cpu: bool = True,
    nan_trial_ids=(),
) -> dict:
    """Write the sweep copy and the start manifest (status ``running``) into a created directory."""
    info = runtime_info or {}
    manifest = {
        "format": 1,
        "name": sweep.name,
        "sweep_hash": sweep.hash,
        "sweep": sweep.resolved,
        "sweep_file": str(Path(sweep_file).resolve()) if sweep_file else None,
        "overrides": overrides or {},
        "seed": sweep.seed,
        "counts": _counts(sweep),
        "versions": package_versions(),
        "git": git_info(),
        "host": platform.node(),
        "device": {k: info.get(k) for k in ("platform", "device_kind", "device_count")},
        "cache_dir": info.get("cache_dir"),
        "xla_flags": info.get("xla_flags"),
        "start_time": now_iso(),
        "argv": list(argv or sys.argv),
        "status": "running",
        "runtime": {"deterministic_cpu": deterministic_cpu, "batch_block": info.get("batch_block")},
        "testing": {"nan_trial_ids": sorted(int(i) for i in nan_trial_ids)},
        "sessions": [_new_session(argv, info)],
    }
    if sweep.chunk_plan is not None:  # why this chunk size ("auto")
        manifest["chunk_plan"] = sweep.chunk_plan.record()
    if info.get("ray"):  # kept by resume
        manifest["runtime"]["ray"] = info["ray"]["address"]
    manifest["results_depend_on"] = results_depend_on(info, manifest["versions"])
    if sweep_text is not None:
        # The text is kept in the manifest too, so a damaged copy can be restored by resume.
        manifest["sweep_copy"] = atomic_write_bytes(store.sweep_copy, sweep_text.encode())
        manifest["sweep_text"] = sweep_text
    store.write_manifest(manifest)
    return manifest


def _load_same(path: Path, manifest: dict) -> Sweep:
    ov = manifest.get("overrides") or {}
    sweep = load_sweep(path, trials=ov.get("trials"), chunk_size=ov.get("chunk_size"))
    # A file that leaves the size to the plan (or ran before "auto" was the default): the run's.
    return with_stored_chunk_size(sweep, manifest) if sweep.chunk_size_auto else sweep


def resume_sweep(
    out,
    *,
    sweep_file=None,
    runtime: Runtime | None = None,
    runtime_overrides: dict | None = None,
    argv=None,
    progress: bool = True,
    log=None,
    use_ray: str | bool | None = None,
    segments: list[int] | None = None,
) -> dict:
    """Continue the run in ``out``; refuse if its sweep (stored copy, original file or
    ``sweep_file``) changed since the run started.

    ``segments``: this session runs only the pending chunks of robots of these lengths (the most
    wanted half of a sweep first, when device time is short); the run stays partial until a
    resume without it runs the rest.

    ``runtime``: run with exactly these settings. Without it the run's recorded settings are
    kept (``recorded_runtime``: device, devices, cache, CPU math), with ``runtime_overrides``
    (``Runtime`` field -> value, e.g. the options given to ``segwalk resume``) applied on top.
    The sub-batch sizes are kept whenever the platform is the same.
    ``use_ray``: a Ray cluster address for this session; None keeps the run's (the manifest's
    ``runtime.ray``, absent for a local run); False runs in this process.
    """
    log = log or _stderr
    store = ResultsDir(out)
    if not store.path.is_dir():
        raise UserError(f"resume: {store.path} is not a directory")
    manifest = store.read_manifest()
    stored = manifest.get("sweep")
    want = manifest.get("sweep_hash")
    if not isinstance(stored, dict) or sweep_hash(stored) != want:
        raise UserError(f"resume: the sweep stored in {store.manifest_path} was modified (hash mismatch)")
    try:
        sweep = sweep_from_dict(stored, source=str(store.manifest_path))
    except SweepError as exc:
        raise UserError([f"resume: the stored sweep no longer validates: {m}" for m in exc.messages]) from None

    if segments is not None and not set(segments) <= set(sweep.groups()):
        raise UserError(
            f"resume: --segments {_listed(segments)}: this sweep's robots have {_listed(sweep.groups())} segments"
        )

    def check(path: Path, what: str, required: bool):
        if not path.is_file():
            if required:
                raise UserError(f"resume: sweep file {path} not found")
            return
        try:
            other = _load_same(path, manifest)
        except SweepError as exc:
            raise UserError(
                [
                    f"resume: {what} {path} changed since the run started and no longer validates: {m}"
                    for m in exc.messages
                ]
            ) from None
        if other.hash != want:
            diff = diff_resolved(sweep.resolved, other.resolved)
            raise UserError(
                f"resume: {what} {path} changed since the run started (hash {want[:12]} -> {other.hash[:12]}: "
                + ", ".join(diff[:6])
                + (", ..." if len(diff) > 6 else "")
                + f"); restore it, or start a new run with `segwalk run {path} --out NEW_DIR`"
            )

    if sweep_file is not None:
        check(Path(sweep_file), "sweep file", True)
    if _copy_restorable(manifest):  # compared byte for byte below, restored if damaged
        copy_damage = check_file(store.sweep_copy, manifest["sweep_copy"], deep=True)
    else:  # results of an older version: the copy must still load as the same sweep
        check(store.sweep_copy, "stored sweep copy", False)
        copy_damage = None
    if sweep_file is None and manifest.get("sweep_file"):
        check(Path(manifest["sweep_file"]), "sweep file", False)
    if manifest.get("status") == "complete":
        rerun, damaged = check_results(sweep, store, manifest)
        if not damaged and copy_damage is None:
            log(f"{store.path}: sweep already complete; nothing to resume")
            return {"status": "already complete", "path": str(store.path), **manifest.get("results", {})}
    store.check_writable("resume")
    store.lock()
    try:
        rerun, damaged = check_results(sweep, store, manifest)
        if copy_damage is not None:
            damaged[SWEEP_COPY] = copy_damage
        for rel, why in damaged.items():
            log(f"damaged: {store.path / rel}: {why}; {_repair_text(rel)}")
        if copy_damage is not None:
            atomic_write_bytes(store.sweep_copy, manifest["sweep_text"].encode())
        store.repair_ledger()
        _clean_temp_files(store)
        for d in (store.chunks_dir, store.phasers_dir, store.timeseries_dir):
            d.mkdir(exist_ok=True)
        if runtime is None:
            known = {f.name for f in dataclasses.fields(Runtime)}
            unknown = sorted(set(runtime_overrides or {}) - known)
            if unknown:
                raise ValueError(f"runtime_overrides: unknown Runtime fields {unknown}")
            runtime = dataclasses.replace(recorded_runtime(manifest), **(runtime_overrides or {}))
        # The session is on record before JAX starts, so a stop at any moment is recorded.
        session = _new_session(argv, {"git": git_info()})
        if warning := code_change_warning(manifest.get("git"), session["git"]):
            log(warning)
        manifest["status"] = "running"
        manifest.setdefault("sessions", []).append(session)
        if damaged:
            session["damaged"] = [f"{rel}: {why}" for rel, why in damaged.items()]
        store.write_manifest(manifest)
        with recorded_session(session, store, manifest):  # JAX's start, and anything before _execute
            address = (manifest.get("runtime") or {}).get("ray") if use_ray is None else (use_ray or None)
            runtime = dataclasses.replace(runtime, ray=address)
            if address and use_ray is None:
                log(f"the run used Ray: resuming on --ray {address} (--local resumes in this process)")
            info = _configure_session(runtime, sweep, log)
            info["runtime_settings"] = runtime_record(runtime, info)
            if use_ray is not None:  # the latest explicit choice is what a later plain resume keeps
                manifest.setdefault("runtime", {})["ray"] = address
            # Keep the sub-batch sizes the run started with, unless the platform changed.
            same_platform = (manifest.get("device") or {}).get("platform") == info.get("platform")
            kept = (manifest.get("runtime") or {}).get("batch_block") if same_platform else None
            info["batch_block"] = batch_blocks(sweep, info.get("platform"), kept)
            info["time_block"] = time_blocks(sweep)
            before = manifest.get("results_depend_on")
            now = results_depend_on(info, package_versions())
            if before is not None and now != before:
                changed = ", ".join(k for k in now if now.get(k) != before.get(k))
                log(
                    f"warning: this session differs from the run's first in {changed}; trials simulated now may "
                    "differ in the last bits from a run without interruption (recorded in the manifest's sessions)"
                )
            info["results_depend_on"] = now
            session.update(info)
            store.write_manifest(manifest)
            nan_ids = manifest.get("testing", {}).get("nan_trial_ids", [])
            done = len(set(store.done_chunks()) - rerun)
            log(f"resuming {sweep.name!r}: {done} of {sweep.n_chunks()} chunks done")
            return _execute(
                sweep,
                store,
                manifest,
                nan_trial_ids=nan_ids,
                progress=progress,
                log=log,
                rerun=rerun,
                segments=segments,
            )
    finally:
        store.unlock()


def _listed(values) -> str:
    return ", ".join(str(v) for v in sorted(set(values)))

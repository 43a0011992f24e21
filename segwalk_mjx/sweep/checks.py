"""What a results directory holds: the checks resume repairs from, and ``segwalk status``.

:func:`check_results` checks every file later work reads, down to the checksums, and says which
chunks to simulate again (``resume``); :func:`status` / :func:`format_status` report progress,
rate and damage from sizes only (``segwalk status``).
"""

from __future__ import annotations

import os
import time

import numpy as np

from segwalk_mjx.sweep.chunk_plan import with_stored_chunk_size
from segwalk_mjx.sweep.config import Sweep, UserError
from segwalk_mjx.sweep.store import SWEEP_COPY, TRIALS, ResultsDir, check_file, file_record


def check_results(sweep: Sweep, store: ResultsDir, manifest: dict) -> tuple[set[int], dict[str, str]]:
    """Check every file of ``store`` that later work reads, down to the checksums.

    Returns (chunk ids to simulate again, damaged file -> problem). A chunk is simulated again
    when its table or a time series of it is damaged, or when it holds the calibration block of
    a case whose Phaser is damaged or missing although rows of the case are done (the refit
    from the same trials gives the same Phaser). A damaged ``trials.parquet`` needs no chunk:
    it is rebuilt from the chunk tables.
    """
    chunks = sweep.chunks()
    keep = sweep.output["timeseries_trials"]

    def expected(entry):  # ledger lines of older versions list no time series
        cid = int(entry["chunk"])
        if not 0 <= cid < len(chunks):
            return []
        ids = chunks[cid].trial_ids
        first = np.array([sweep.cases[int(c)].first_trial for c in sweep.case_of(ids)], dtype=np.int64)
        return [store.relative(store.timeseries_path(int(t))) for t in ids[ids - first < keep]]

    check = store.check_done(deep=True, expected=expected)
    rerun = set(check.rerun)
    damaged = dict(check.damaged)
    cases_done = set()
    for cid in check.done:
        if 0 <= cid < len(chunks):
            cases_done.update(int(c) for c in np.unique(sweep.case_of(chunks[cid].trial_ids)))
    bad_cases = []
    for c in sorted(cases_done):
        rel = store.relative(store.phaser_path(c))
        why = check.phasers.get(c) or store.check_phaser(c) or (None if store.phaser_path(c).is_file() else "missing")
        if why is not None:
            damaged[rel] = why
            bad_cases.append(c)
    if bad_cases:
        calib = set(np.concatenate([sweep.calibration_ids(sweep.cases[c]) for c in bad_cases]).tolist())
        rerun.update(ch.chunk_id for ch in chunks if calib.intersection(ch.trial_ids.tolist()))
    if manifest.get("status") == "complete":
        why = store.check_table(manifest, deep=True)
        if why is not None:
            damaged[store.relative(store.trials_path)] = why
    return rerun, damaged


def _copy_restorable(manifest: dict) -> bool:
    rec, text = manifest.get("sweep_copy"), manifest.get("sweep_text")
    return isinstance(rec, dict) and isinstance(text, str) and file_record(text.encode()) == rec


def _repair_text(rel: str) -> str:
    if rel == SWEEP_COPY:
        return "restoring it from manifest.json"
    if rel == TRIALS:
        return "rebuilding it from the chunk tables"
    if rel.startswith("phasers/"):
        return "re-running the chunks of its calibration trials to fit it again"
    return "re-running its chunk"


# ---------------------------------------------------------------------------------------------
# Status.


def _fmt_s(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


def _session_start(session: dict) -> float | None:
    if session.get("start_epoch") is not None:
        return float(session["start_epoch"])
    try:  # older manifests: second resolution is enough for a rate
        return time.mktime(time.strptime(session["start_time"], "%Y-%m-%dT%H:%M:%S%z"))
    except (KeyError, TypeError, ValueError):
        return None


def status(out) -> dict:
    """Progress of the results directory ``out``: its manifest, ledger and a check of its files.

    ``state``: running (a process holds the lock), interrupted, partial (``resume --segments``
    ran), complete, or damaged (complete,
    but a file is damaged: resume repairs it). ``damaged`` maps each damaged file to its problem
    (sizes are compared here; resume also compares checksums). The rate is that of the latest
    session, over its whole wall time so far (compile included, so it errs low at first); an ETA
    is given only while a process is running.
    """
    store = ResultsDir(out)
    if not store.path.is_dir():
        raise UserError(f"status: {store.path} is not a directory")
    manifest = store.read_manifest()
    counts = manifest.get("counts", {})
    check = store.check_done(deep=False)
    entries = list(check.done.values())
    total_chunks = int(counts.get("chunks", 0))
    total_trials = int(counts.get("trials", 0))
    damaged = dict(check.damaged)
    if _copy_restorable(manifest):
        why = check_file(store.sweep_copy, manifest["sweep_copy"], deep=False)
        if why is not None:
            damaged[SWEEP_COPY] = why
    complete = manifest.get("status") == "complete"
    if complete:
        why = store.check_table(manifest, deep=False)
        if why is not None:
            damaged[store.relative(store.trials_path)] = why
    running_now = _lock_held(store)
    if running_now:
        state = "running"
    elif complete:
        state = "damaged" if damaged else "complete"
    elif manifest.get("status") == "partial":
        state = "partial"
    else:
        state = "interrupted"
    info = {
        "path": str(store.path),
        "name": manifest.get("name"),
        "sweep_hash": manifest.get("sweep_hash"),
        "status": manifest.get("status"),
        "state": state,
        "running_now": running_now,
        "chunks_done": len(entries),
        "chunks_total": total_chunks,
        "trials_done": sum(int(e.get("trials", 0)) for e in entries),
        "trials_total": total_trials,
        "diverged": sum(int(e.get("diverged", 0)) for e in entries),
        "fell": sum(int(e.get("fell", 0)) for e in entries),
        "damaged": damaged,
        "session": None,
        "rate_chunks_per_s": None,
        "eta_s": None,
    }
    sessions = manifest.get("sessions") or []
    ledger = store.read_ledger()
    # The session to take the rate from: the current one while running, else the last that did work.
    pick = len(sessions) - 1
    if not running_now:
        worked = [int(e["session"]) for e in ledger if isinstance(e.get("session"), int)]
        pick = max(worked) if worked else pick
    if 0 <= pick < len(sessions):
        start = _session_start(sessions[pick])
        mine = [e for e in ledger if e.get("session") == pick and isinstance(e.get("t"), (int, float))]
        end = time.time() if running_now and pick == len(sessions) - 1 else max((e["t"] for e in mine), default=None)
        info["session"] = {
            "index": pick,
            "start_time": sessions[pick].get("start_time"),
            "chunks": len(mine),
            "wall_s": round(end - start, 3) if start is not None and end is not None else None,
        }
        if mine and start is not None:
            span = max(e["t"] for e in mine) - start
            if span > 0:
                info["rate_chunks_per_s"] = len(mine) / span
    remaining = total_chunks - len(entries)
    if running_now and remaining > 0 and info["rate_chunks_per_s"]:
        # Time since the last chunk already counts towards the next one.
        since = time.time() - max(e["t"] for e in mine)
        info["eta_s"] = max(remaining / info["rate_chunks_per_s"] - since, 0.0)
    return info


def _lock_held(store: ResultsDir) -> bool:
    import fcntl

    try:
        fd = os.open(store.path / ".lock", os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)


def format_status(info: dict) -> str:
    path = info.get("path", "DIR")
    state = info["state"]
    text = {
        "interrupted": f"interrupted (continue with `segwalk resume {path}`)",
        "partial": f"partial: the last session ran some robots' chunks (`segwalk resume {path}` runs the rest)",
        "damaged": f"complete but damaged (`segwalk resume {path}` repairs it)",
    }.get(state, state)
    lines = [
        f"sweep {info['name']!r} (hash {str(info['sweep_hash'])[:12]}): {text}",
        f"  chunks {info['chunks_done']}/{info['chunks_total']}, trials {info['trials_done']}/{info['trials_total']}",
        f"  diverged {info['diverged']}, fell {info['fell']}",
    ]
    for rel, why in info.get("damaged", {}).items():
        lines.append(f"  damaged: {rel}: {why}; `segwalk resume {path}` re-runs or rebuilds it")
    sess, rate = info.get("session"), info.get("rate_chunks_per_s")
    if state == "running":
        if rate:
            eta = f", ETA {_fmt_s(info['eta_s'])}" if info.get("eta_s") is not None else ""
            lines.append(f"  rate {rate * 60:.3g} chunks/min since this session started (compile included){eta}")
        elif sess and sess.get("wall_s") is not None:
            lines.append(f"  no chunk finished yet in this session (started {_fmt_s(sess['wall_s'])} ago)")
    elif sess and sess["chunks"] and rate:
        lines.append(
            f"  last session: {sess['chunks']} chunks in {_fmt_s(sess['wall_s'])} ({rate * 60:.3g} chunks/min)"
        )
    return "\n".join(lines)


def diff_resolved(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Differences of two resolved sweeps, one "key old -> new" per leaf."""
    out = []
    for k in sorted(set(a) | set(b)):
        key = f"{prefix}{k}"
        va, vb = a.get(k, "<unset>"), b.get(k, "<unset>")
        if isinstance(va, dict) and isinstance(vb, dict) and not ({"range", "uniform"} & (set(va) | set(vb))):
            out += diff_resolved(va, vb, key + ".")
        elif va != vb:
            out.append(f"{key} {va!r} -> {vb!r}")
    return out


def prepare_run_dir(sweep: Sweep, out) -> ResultsDir | dict:
    """Check ``out`` for ``segwalk run``: a ResultsDir to start in, or a dict if already complete."""
    store = ResultsDir(out)
    p = store.path
    if p.exists() and not p.is_dir():
        raise UserError(f"cannot write results directory {p}: it is a file; choose another --out")
    if store.has_manifest():
        m = store.read_manifest()
        if sweep.chunk_size_auto:  # the same sweep, if it is, ran at the size its run planned
            sweep = with_stored_chunk_size(sweep, m)
        if m.get("sweep_hash") != sweep.hash:
            raise UserError(
                f"--out {p} already holds results of another sweep ({m.get('name')!r}, hash "
                f"{str(m.get('sweep_hash'))[:12]} vs {sweep.hash[:12]}); choose another --out, or continue that "
                f"sweep with `segwalk resume {p}`"
            )
        if m.get("status") == "complete":
            why = store.check_table(m, deep=False)
            if why is None:
                return {"status": "already complete", "path": str(p), **m.get("results", {})}
            raise UserError(
                f"--out {p} holds this sweep's results, but {store.trials_path.name} is damaged ({why}); "
                f"repair it with `segwalk resume {p}`"
            )
        raise UserError(f"--out {p} holds an unfinished run of this sweep; continue it with `segwalk resume {p}`")
    if p.is_dir() and not store.is_empty_dir():
        raise UserError(f"--out {p} is not empty and holds no segwalk manifest; choose another --out")
    # Walk up to the first existing parent to report a file in the way or a read-only place.
    parent = p
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UserError(f"cannot write results directory {p}: {parent} is a file; choose another --out")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"cannot write results directory {p}: {parent} is not writable; choose another --out")
    return store

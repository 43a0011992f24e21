"""Results directory of one sweep: manifest, ledger, chunk tables, phasers, time series.

Layout of ``DIR``::

    manifest.json          resolved sweep, its sha256, versions, device, status (atomic rewrite)
    sweep.toml             copy of the sweep file the run started from
    ledger.jsonl           one JSON line per finished chunk (append + fsync)
    chunks/chunk_XXXXX.parquet    rows of one chunk (atomic)
    phasers/case_XXXXXX.npz       Phaser of one case, or a failure marker (atomic)
    timeseries/trial_XXXXXX.npz   kept time series of one trial (atomic)
    trials.parquet         all rows sorted by trial_id, written when every chunk is done
    figures/, report.md    written by ``segwalk report``
    .lock                  flock held by the running process

:class:`ResultsDir` is the one owner of these names and of the Phaser file format (``save_phaser``,
``save_phaser_failure``, ``read_phaser``); ``segwalk report`` and the tools go through it, the
engine takes its paths from it, and the chunk runner reads and writes Phasers through it.

The files are written and checked by :mod:`.files` (atomic writes, sizes and sha256 recorded):
a kill at any moment loses at most the chunk in flight, and a file damaged later is found by
:meth:`ResultsDir.check_done`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import json
import os
import time
from pathlib import Path

import numpy as np

from segwalk_mjx.errors import UserError
from segwalk_mjx.sweep.files import (  # noqa: F401  (re-exported: their old home)
    NPZ_READ_ERRORS,
    _json_default,
    atomic_write,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_npz,
    atomic_write_parquet,
    check_file,
    file_record,
    read_npz,
)

MANIFEST = "manifest.json"
LEDGER = "ledger.jsonl"
SWEEP_COPY = "sweep.toml"
TRIALS = "trials.parquet"
CHUNKS = "chunks"
PHASERS = "phasers"
TIMESERIES = "timeseries"
FIGURES = "figures"
REPORT = "report.md"


def id_of(path: Path) -> int:
    """The integer id in a ``chunk_XXXXX``, ``case_XXXXXX`` or ``trial_XXXXXX`` file name."""
    return int(Path(path).stem.split("_", 1)[1])


def phaser_failure_arrays(message: str) -> dict:
    """The Phaser file's marker of a failed fit (``failed``, ``error``)."""
    return {"failed": np.array(True), "error": np.array(message)}


def phaser_arrays_failed(arrays) -> bool:
    """Whether Phaser file arrays (or their dict) are the failure marker."""
    return bool(np.asarray(arrays.get("failed", False)))


@dataclasses.dataclass(frozen=True)
class SavedPhaser:
    """What ``phasers/case_XXXXXX.npz`` of one case holds.

    Attributes:
        phaser: the Phaser, or None when ``status`` is not ``"ok"``.
        status: ``"ok"``, ``"missing"``, ``"unreadable"`` (damaged file), ``"failed"`` (the
            sweep's fit failed and saved a failure marker) or ``"invalid"`` (arrays that do not
            make a Phaser).
        reason: the status in words, for reports and warnings.
    """

    phaser: object
    status: str
    reason: str


@dataclasses.dataclass
class DirCheck:
    """What :meth:`ResultsDir.check_done` found."""

    done: dict[int, dict] = dataclasses.field(default_factory=dict)  # chunk id -> ledger entry, files intact
    rerun: set[int] = dataclasses.field(default_factory=set)  # in the ledger, but a file of it is damaged
    damaged: dict[str, str] = dataclasses.field(default_factory=dict)  # relative path -> problem
    phasers: dict[int, str] = dataclasses.field(default_factory=dict)  # case id -> problem of its Phaser file


class ResultsDir:
    """Paths and file operations of one results directory."""

    def __init__(self, path):
        self.path = Path(path)
        self.manifest_path = self.path / MANIFEST
        self.ledger_path = self.path / LEDGER
        self.sweep_copy = self.path / SWEEP_COPY
        self.trials_path = self.path / TRIALS
        self.chunks_dir = self.path / CHUNKS
        self.phasers_dir = self.path / PHASERS
        self.timeseries_dir = self.path / TIMESERIES
        self.figures_dir = self.path / FIGURES
        self.report_path = self.path / REPORT
        self._lock_fd: int | None = None

    # ---- checks ------------------------------------------------------------------------------
    def has_manifest(self) -> bool:
        return self.manifest_path.is_file()

    def read_manifest(self) -> dict:
        try:
            return json.loads(self.manifest_path.read_text())
        except FileNotFoundError:
            raise UserError(f"{self.path} holds no {MANIFEST}: not a segwalk results directory") from None
        except NotADirectoryError:
            raise UserError(f"{self.path} is not a directory") from None
        except (OSError, ValueError) as exc:
            raise UserError(f"cannot read {self.manifest_path}: {exc}") from None

    def create(self) -> None:
        """Create the directory tree; clear UserError when that is impossible."""
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            for d in (self.chunks_dir, self.phasers_dir, self.timeseries_dir):
                d.mkdir(exist_ok=True)
            probe = self.path / f".write_probe{os.getpid()}"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            reason = exc.strerror or str(exc)
            if exc.errno in (errno.ENOTDIR, errno.EEXIST) and not self.path.is_dir():
                reason = "a file is in the way"
            raise UserError(f"cannot write results directory {self.path}: {reason}; choose another --out") from None

    def is_empty_dir(self) -> bool:
        """Empty, or only the skeleton a run leaves when killed before its manifest was written."""
        if not self.path.is_dir():
            return False
        for entry in self.path.iterdir():
            name = entry.name
            if entry.is_dir() and name in (CHUNKS, PHASERS, TIMESERIES) and not any(entry.iterdir()):
                continue
            if entry.is_file() and (name in (SWEEP_COPY, ".lock") or ".tmp" in name or name.startswith(".write_probe")):
                continue
            return False
        return True

    def check_writable(self, what: str) -> None:
        """UserError unless every file a run writes or appends to can be written (no work before)."""
        try:
            for d in (self.path, self.chunks_dir, self.phasers_dir, self.timeseries_dir):
                if d.is_dir():
                    probe = d / f".write_probe{os.getpid()}"
                    probe.write_bytes(b"")
                    probe.unlink()
            for f in (self.ledger_path, self.path / ".lock"):  # appended to, not replaced
                if f.exists():
                    with open(f, "ab"):  # opening to append writes nothing
                        pass
        except OSError as exc:
            raise UserError(
                f"{what}: cannot write in results directory {self.path} ({exc.strerror or exc}); make it writable "
                f"(chmod -R u+w {self.path}) or work on a copy of it"
            ) from None

    # ---- lock --------------------------------------------------------------------------------
    def lock(self) -> None:
        """Hold an exclusive flock on DIR/.lock for this process (released at exit or kill)."""
        try:
            fd = os.open(self.path / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise UserError(
                f"cannot write {self.path / '.lock'} ({exc.strerror or exc}); is {self.path} writable?"
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise UserError(f"{self.path} is in use by another segwalk process; wait for it to finish") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock_fd = fd

    def unlock(self) -> None:
        if self._lock_fd is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
                os.close(self._lock_fd)
            self._lock_fd = None

    # ---- manifest ----------------------------------------------------------------------------
    def write_manifest(self, manifest: dict) -> None:
        atomic_write_json(self.manifest_path, manifest)

    # ---- ledger ------------------------------------------------------------------------------
    def repair_ledger(self) -> None:
        """Drop a torn last line (a kill during an append) so the next append starts clean."""
        try:
            data = self.ledger_path.read_bytes()
        except FileNotFoundError:
            return
        if data and not data.endswith(b"\n"):
            keep = data[: data.rfind(b"\n") + 1]
            atomic_write_bytes(self.ledger_path, keep)

    def read_ledger(self) -> list[dict]:
        """Parsed ledger entries (torn or malformed lines are ignored)."""
        try:
            lines = self.ledger_path.read_text().splitlines()
        except FileNotFoundError:
            return []
        out = []
        for line in lines:
            try:
                entry = json.loads(line)
            except ValueError:
                continue
            if isinstance(entry, dict) and "chunk" in entry:
                out.append(entry)
        return out

    def append_ledger(self, entry: dict) -> None:
        line = json.dumps(entry, default=_json_default, separators=(",", ":")) + "\n"
        with open(self.ledger_path, "a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())

    def done_chunks(self, deep: bool = False) -> dict[int, dict]:
        """Ledger entries by chunk id whose files check out (last entry wins)."""
        return self.check_done(deep=deep).done

    def check_done(self, *, deep: bool, expected=None) -> DirCheck:
        """Check the files of every chunk in the ledger (see :class:`DirCheck`).

        ``deep``: compare checksums (resume, report); otherwise sizes only (status).
        ``expected(entry)``: relative paths of time series a ledger line of an older version did
        not record (resume knows them from the sweep).
        """
        last: dict[int, dict] = {}
        for entry in self.read_ledger():
            last[int(entry["chunk"])] = entry
        out = DirCheck()
        seen: dict[str, str | None] = {}

        def check(rel: str, record, rows=None) -> str | None:
            if rel not in seen:
                seen[rel] = check_file(self.path / rel, record, deep=deep, rows=rows)
                if seen[rel] is not None:
                    out.damaged[rel] = seen[rel]
            return seen[rel]

        for cid, entry in sorted(last.items()):
            files = entry.get("files") or {}
            table = self.relative(self.chunk_path(cid))
            bad = check(table, files.get(table), rows=int(entry.get("trials", -1)) if table not in files else None)
            for rel, record in files.items():
                if rel == table:
                    continue
                problem = check(rel, record)
                if problem is None:
                    continue
                if rel.startswith(f"{PHASERS}/"):
                    out.phasers[id_of(Path(rel))] = problem
                else:
                    bad = bad or problem
            if expected is not None and not files:
                for rel in expected(entry):
                    bad = check(rel, None) or bad
            if bad is None:
                out.done[cid] = entry
            else:
                out.rerun.add(cid)
        return out

    def check_phaser(self, case_id: int, deep: bool = True) -> str | None:
        """Why the Phaser file of ``case_id`` is unusable (None: fine or not written yet)."""
        path = self.phaser_path(case_id)
        if not path.exists():
            return None
        problem = check_file(path, None, deep=deep)
        if problem is None and deep:
            from segwalk_mjx.metrics.phaser import Phaser

            try:
                data = read_npz(path)
                if not phaser_arrays_failed(data):
                    Phaser.from_dict(data)
            except Exception as exc:
                return f"not a Phaser ({type(exc).__name__})"
        return problem

    # ---- phasers -----------------------------------------------------------------------------
    def save_phaser(self, case_id: int, phaser) -> dict:
        """Write the Phaser of ``case_id``; returns its file record."""
        return atomic_write_npz(self.phaser_path(case_id), phaser.to_dict())

    def save_phaser_failure(self, case_id: int, message: str) -> dict:
        """Write the marker of a failed Phaser fit (so resume and report know it failed)."""
        return atomic_write_npz(self.phaser_path(case_id), phaser_failure_arrays(message))

    def save_phaser_arrays(self, case_id: int, arrays: dict) -> dict:
        """Write a fit in the form it travels between processes: ``Phaser.to_dict()`` or
        :func:`phaser_failure_arrays`; returns its file record."""
        return atomic_write_npz(self.phaser_path(case_id), arrays)

    def read_phaser(self, case_id: int) -> SavedPhaser:
        """The saved Phaser of ``case_id``, or why there is none (see :class:`SavedPhaser`)."""
        from segwalk_mjx.metrics.phaser import Phaser

        path = self.phaser_path(case_id)
        if not path.is_file():
            return SavedPhaser(None, "missing", "no saved Phaser")
        try:
            data = read_npz(path)
        except NPZ_READ_ERRORS as exc:
            return SavedPhaser(None, "unreadable", f"saved Phaser unreadable ({type(exc).__name__})")
        if phaser_arrays_failed(data):
            error = str(np.asarray(data.get("error", "")))[:120]
            return SavedPhaser(None, "failed", f"Phaser fit failed in the sweep ({error})")
        try:
            return SavedPhaser(Phaser.from_dict(data), "ok", "saved Phaser")
        except (KeyError, ValueError, TypeError) as exc:
            return SavedPhaser(None, "invalid", f"saved Phaser invalid ({type(exc).__name__})")

    def phaser_case_ids(self) -> list[int]:
        """Case ids with a Phaser file (sorted)."""
        paths = self.phasers_dir.glob("case_*.npz") if self.phasers_dir.is_dir() else []
        return sorted(_ids(paths))

    # ---- time series -------------------------------------------------------------------------
    def timeseries_ids(self) -> list[int]:
        """Trial ids with a saved time series (sorted)."""
        paths = self.timeseries_dir.glob("trial_*.npz") if self.timeseries_dir.is_dir() else []
        return sorted(_ids(paths))

    def read_timeseries(self, trial_id: int) -> dict[str, np.ndarray]:
        """The saved observation dict of one trial; raises one of NPZ_READ_ERRORS."""
        return read_npz(self.timeseries_path(trial_id))

    def chunk_table_paths(self) -> list[Path]:
        """The chunk tables present, in chunk order."""
        return sorted(self.chunks_dir.glob("chunk_*.parquet")) if self.chunks_dir.is_dir() else []

    def check_table(self, manifest: dict, deep: bool = True) -> str | None:
        """Why ``trials.parquet`` of a complete run cannot be trusted (None: it checks out)."""
        results = manifest.get("results") or {}
        return check_file(self.trials_path, results.get("table"), deep=deep, rows=results.get("trials"))

    def relative(self, path) -> str:
        return Path(path).relative_to(self.path).as_posix()

    # ---- files -------------------------------------------------------------------------------
    def chunk_path(self, chunk_id: int) -> Path:
        return self.chunks_dir / f"chunk_{int(chunk_id):05d}.parquet"

    def phaser_path(self, case_id: int) -> Path:
        return self.phasers_dir / f"case_{int(case_id):06d}.npz"

    def timeseries_path(self, trial_id: int) -> Path:
        return self.timeseries_dir / f"trial_{int(trial_id):06d}.npz"

    def write_chunk(self, chunk_id: int, frame) -> dict:
        """Write a chunk's rows; returns the file record for its ledger line."""
        return atomic_write_parquet(self.chunk_path(chunk_id), frame)


def _ids(paths) -> list[int]:
    """Ids of the file names that carry one (stray names such as ``case_x.npz`` are skipped)."""
    out = []
    for path in paths:
        try:
            out.append(id_of(path))
        except ValueError:
            continue
    return out


def now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime())


@contextlib.contextmanager
def recorded_session(session: dict, store: ResultsDir, manifest: dict, t0: float | None = None):
    """Record in ``session`` how the block ended if it raised: failed, or interrupted (with the
    signal), also when the signal watcher stops the process while the main thread is in XLA."""
    from segwalk_mjx import signals

    t0 = time.time() if t0 is None else t0

    def stopped(status: str, signum: int | None = None):
        session.update(end_time=now_iso(), wall_s=round(time.time() - t0, 3), status=status)
        if signum is not None:
            session["signal"] = signals.describe(signum)
        with contextlib.suppress(Exception):
            store.write_manifest(manifest)

    handle = signals.on_stop(lambda signum: stopped("interrupted", signum))
    try:
        yield
    except BaseException as exc:
        if not isinstance(exc, Exception):
            signals.acknowledge()  # we are stopping: do not raise it again
        stopped("failed" if isinstance(exc, Exception) else "interrupted", getattr(exc, "signum", None))
        raise
    finally:
        signals.remove(handle)

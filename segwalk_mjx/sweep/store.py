"""Results directory of one sweep: manifest, ledger, chunk tables, phasers, time series.

Layout of ``DIR``::

    manifest.json          resolved sweep, its sha256, versions, device, status (atomic rewrite)
    sweep.toml             copy of the sweep file the run started from
    ledger.jsonl           one JSON line per finished chunk (append + fsync)
    chunks/chunk_XXXXX.parquet    rows of one chunk (atomic)
    phasers/case_XXXXXX.npz       Phaser of one case, or a failure marker (atomic)
    timeseries/trial_XXXXXX.npz   kept time series of one trial (atomic)
    trials.parquet         all rows sorted by trial_id, written when every chunk is done
    .lock                  flock held by the running process

Every file is written to a temporary name in its own directory, flushed, fsync'ed and moved in
place with ``os.replace``; the ledger line of a chunk is appended only after its files are in
place. A kill at any moment therefore loses at most the chunk in flight: on resume a chunk
counts as done only when it is in the ledger *and* its file exists.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import io
import json
import os
import time
from pathlib import Path

import numpy as np

from segwalk_mjx.sweep.config import UserError

MANIFEST = "manifest.json"
LEDGER = "ledger.jsonl"
SWEEP_COPY = "sweep.toml"
TRIALS = "trials.parquet"


def _fsync_dir(path: Path):
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path: Path, write) -> None:
    """Write ``path`` atomically: ``write(fileobj)`` fills a temporary file in the same directory."""
    path = Path(path)
    tmp = path.parent / f".{path.name}.tmp{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(path.parent)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    atomic_write(path, lambda f: f.write(data))


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n").encode())


def atomic_write_npz(path: Path, arrays: dict) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def atomic_write_parquet(path: Path, frame) -> None:
    buf = io.BytesIO()
    frame.to_parquet(buf, index=False)
    atomic_write_bytes(path, buf.getvalue())


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


class ResultsDir:
    """Paths and file operations of one results directory."""

    def __init__(self, path):
        self.path = Path(path)
        self.manifest_path = self.path / MANIFEST
        self.ledger_path = self.path / LEDGER
        self.sweep_copy = self.path / SWEEP_COPY
        self.trials_path = self.path / TRIALS
        self.chunks_dir = self.path / "chunks"
        self.phasers_dir = self.path / "phasers"
        self.timeseries_dir = self.path / "timeseries"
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
            if entry.is_dir() and name in ("chunks", "phasers", "timeseries") and not any(entry.iterdir()):
                continue
            if entry.is_file() and (name in (SWEEP_COPY, ".lock") or ".tmp" in name or name.startswith(".write_probe")):
                continue
            return False
        return True

    # ---- lock --------------------------------------------------------------------------------
    def lock(self) -> None:
        """Hold an exclusive flock on DIR/.lock for this process (released at exit or kill)."""
        fd = os.open(self.path / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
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

    def done_chunks(self) -> dict[int, dict]:
        """Ledger entries by chunk id whose chunk file exists (last entry wins)."""
        done = {}
        for entry in self.read_ledger():
            if self.chunk_path(int(entry["chunk"])).is_file():
                done[int(entry["chunk"])] = entry
        return done

    # ---- files -------------------------------------------------------------------------------
    def chunk_path(self, chunk_id: int) -> Path:
        return self.chunks_dir / f"chunk_{chunk_id:05d}.parquet"

    def phaser_path(self, case_id: int) -> Path:
        return self.phasers_dir / f"case_{case_id:06d}.npz"

    def timeseries_path(self, trial_id: int) -> Path:
        return self.timeseries_dir / f"trial_{trial_id:06d}.npz"

    def write_chunk(self, chunk_id: int, frame) -> Path:
        path = self.chunk_path(chunk_id)
        atomic_write_parquet(path, frame)
        return path


def now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime())

"""Crash-safe file writes and the checks of files read back, for results directories.

Every file is written to a temporary name in its own directory, flushed, fsync'ed and moved in
place with ``os.replace``; the ledger line of a chunk is appended only after its files are in
place, and records their sizes and sha256 (``files``); ``results.table`` in the manifest does
the same for ``trials.parquet``. A kill at any moment therefore loses at most the chunk in
flight, and a file damaged later (truncated, overwritten, torn by a full disk) is found by the
checks of :meth:`.store.ResultsDir.check_done`: a chunk counts as done only when its ledger line, its
table, its time series and the Phasers of its cases all check out.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import threading
import zipfile
from pathlib import Path

import numpy as np

# The damage an npz read can show: a missing or truncated file, a torn zip, a bad array header.
NPZ_READ_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile)


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file, read eagerly (no pickles); raises one of NPZ_READ_ERRORS."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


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
    # Per thread: the signal watcher may record a stop while the main thread writes the manifest.
    tmp = path.parent / f".{path.name}.tmp{os.getpid()}.{threading.get_ident()}"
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


def file_record(data: bytes) -> dict:
    """What a later check compares a file with: its size and sha256."""
    return {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def atomic_write_bytes(path: Path, data: bytes) -> dict:
    """Write ``data`` atomically; returns its :func:`file_record`."""
    atomic_write(path, lambda f: f.write(data))
    return file_record(data)


def atomic_write_json(path: Path, obj) -> dict:
    return atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n").encode())


def atomic_write_npz(path: Path, arrays: dict) -> dict:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def atomic_write_parquet(path: Path, frame) -> dict:
    buf = io.BytesIO()
    frame.to_parquet(buf, index=False)
    return atomic_write_bytes(path, buf.getvalue())


# ---- checks of files read back ---------------------------------------------------------------
def check_file(path: Path, record: dict | None = None, *, deep: bool = True, rows: int | None = None) -> str | None:
    """Why ``path`` cannot be trusted, or None when it checks out.

    With a ``record`` (from the ledger or manifest) the size is compared, and with ``deep`` the
    sha256 too. Without one (results of an older version) the file is parsed: a parquet table's
    footer (``deep``: every column) and row count ``rows``, an npz's zip directory (``deep``: every
    array, which checks the zip CRCs).
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        return f"unreadable ({exc.strerror or exc})"
    if record is not None:
        want = int(record.get("bytes", -1))
        if size != want:
            return f"truncated ({size} of {want} bytes)" if size < want else f"{size} bytes, expected {want}"
        if deep and record.get("sha256"):
            try:
                digest = hashlib.sha256(path.read_bytes()).hexdigest()
            except OSError as exc:
                return f"unreadable ({exc.strerror or exc})"
            if digest != record["sha256"]:
                return "contents changed since written (sha256 mismatch)"
        return None
    try:
        if path.suffix == ".parquet":
            import pyarrow.parquet as pq

            n = pq.read_table(path).num_rows if deep else pq.read_metadata(path).num_rows
            if rows is not None and n != rows:
                return f"{n} rows, expected {rows}"
        elif path.suffix == ".npz":
            with zipfile.ZipFile(path) as z:
                if deep and z.testzip() is not None:
                    return "corrupt (zip CRC mismatch)"
            if deep:
                with np.load(path, allow_pickle=False) as z:
                    for k in z.files:
                        z[k]
        elif path.suffix == ".json":
            json.loads(path.read_text())
    except Exception as exc:  # any parse failure means the file is damaged
        first = str(exc).splitlines()[0][:120] if str(exc) else ""
        return f"unreadable ({type(exc).__name__}{': ' + first if first else ''})"
    return None


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")

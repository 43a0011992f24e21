"""Loading a results directory for reporting: :class:`Results` and :func:`load_results`.

Works on complete and unfinished runs: without ``trials.parquet`` the rows come from the chunk
tables (a torn chunk table of an interrupted run is noted and skipped), and damaged time series
or Phasers are noted rather than fatal. File names and the Phaser file format are
:class:`~segwalk_mjx.sweep.store.ResultsDir`'s.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd

from segwalk_mjx.errors import UserError
from segwalk_mjx.metrics.defaults import METRIC_DEFAULTS
from segwalk_mjx.sweep.store import CHUNKS, MANIFEST, NPZ_READ_ERRORS, TRIALS, ResultsDir


@dataclasses.dataclass
class Results:
    """A loaded results directory.

    Attributes:
        path: the directory.
        manifest: parsed ``manifest.json`` ({} when missing).
        trials: one row per finished trial (columns of ``trials.parquet``).
        partial: True when ``trials.parquet`` is missing and the rows come from chunk tables.
        notes: problems met while loading (shown in the report).
    """

    path: Path
    manifest: dict
    trials: pd.DataFrame
    partial: bool = False
    notes: list = dataclasses.field(default_factory=list)
    _phasers: dict = dataclasses.field(default_factory=dict, repr=False)
    _series: dict = dataclasses.field(default_factory=dict, repr=False)

    @property
    def store(self) -> ResultsDir:
        """The directory's files (names, Phaser and time-series reads)."""
        return ResultsDir(self.path)

    @property
    def metrics(self) -> dict:
        resolved = (self.manifest.get("sweep") or {}).get("metrics") or {}
        return {**METRIC_DEFAULTS, **{k: v for k, v in resolved.items() if v is not None}}

    @property
    def timeseries_every(self) -> int:
        return int(((self.manifest.get("sweep") or {}).get("output") or {}).get("timeseries_every", 1) or 1)

    def timeseries_ids(self) -> list[int]:
        """Trial ids with a saved time series."""
        return self.store.timeseries_ids()

    def load_timeseries(self, trial_id: int) -> dict | None:
        """The saved observation dict of one trial (None when missing or unreadable)."""
        if trial_id in self._series:
            return self._series[trial_id]
        store = self.store
        out = None
        try:
            out = store.read_timeseries(trial_id)
        except NPZ_READ_ERRORS as exc:  # damaged file
            path = store.timeseries_path(trial_id)
            if path.exists():
                self.notes.append(f"time series {path.name} unreadable ({type(exc).__name__})")
        self._series[trial_id] = out
        return out

    def saved_phaser(self, case_id: int):
        """(Phaser or None, reason) from ``phasers/case_XXXXXX.npz``."""
        saved = self.store.read_phaser(case_id)
        return saved.phaser, saved.reason

    def case_rows(self, case_id: int) -> pd.DataFrame:
        return self.trials[self.trials["case_id"] == case_id]


def _empty_trials() -> pd.DataFrame:
    columns = {
        "trial_id": "int64",
        "case_id": "int64",
        "n_segments": "int64",
        "terrain": "object",
        "lock_time_periods": "float64",
        "steady_error_mean_rad": "float64",
        "speed_mps": "float64",
        "period_s": "float64",
        "fell": "bool",
        "diverged": "bool",
    }
    return pd.DataFrame({k: pd.Series(dtype=v) for k, v in columns.items()})


def _normalise_trials(df: pd.DataFrame) -> pd.DataFrame:
    """Fill columns the report needs but an older or partial table may lack."""
    df = df.copy()
    defaults = {
        "lock_time_periods": np.nan,
        "steady_error_mean_rad": np.nan,
        "speed_mps": np.nan,
        "period_s": np.nan,
        "fell": False,
        "diverged": False,
        "case_id": -1,
        "n_segments": -1,
        "terrain": "?",
    }
    for k, v in defaults.items():
        if k not in df:
            df[k] = v
    df["fell"] = df["fell"].fillna(False).astype(bool)
    df["diverged"] = df["diverged"].fillna(False).astype(bool)
    if "left_terrain" in df:  # absent from rows written before the column existed
        df["left_terrain"] = df["left_terrain"].astype("boolean").fillna(False).astype(bool)
    df["terrain"] = df["terrain"].astype(str)
    df["n_segments"] = df["n_segments"].astype(np.int64)
    df["case_id"] = df["case_id"].astype(np.int64)
    for k in ("lock_time_periods", "steady_error_mean_rad", "speed_mps", "period_s"):
        df[k] = pd.to_numeric(df[k], errors="coerce").astype(np.float64)
    if "trial_id" in df:
        df = df.sort_values("trial_id", kind="stable").reset_index(drop=True)
    return df


def load_results(results_dir: str | Path, command: str = "report") -> Results:
    """Read a results directory (complete or not) for reporting; errors name ``command``."""
    path = Path(results_dir)
    store = ResultsDir(path)
    if not path.is_dir() or not any((path / name).exists() for name in (MANIFEST, TRIALS, CHUNKS)):
        what = "is not a directory" if not path.is_dir() else f"holds no {MANIFEST}, {TRIALS} or {CHUNKS}/"
        raise UserError(f"{command}: {path} {what}: not a segwalk results directory")
    notes = []
    try:
        manifest = json.loads(store.manifest_path.read_text())
    except FileNotFoundError:
        manifest = {}
        notes.append(f"{MANIFEST} missing")
    except (OSError, ValueError) as exc:
        manifest = {}
        notes.append(f"{MANIFEST} unreadable ({type(exc).__name__})")
    partial = False
    trials_path = store.trials_path
    if trials_path.is_file():
        try:
            df = pd.read_parquet(trials_path)
        except Exception as exc:  # damaged: name it (`segwalk resume` rebuilds it from the chunks)
            raise UserError(f"{command}: {trials_path} is damaged ({type(exc).__name__})") from None
    else:
        partial = True
        frames = []
        chunks = store.chunk_table_paths()
        for p in chunks:
            try:
                frames.append(pd.read_parquet(p))
            except Exception as exc:  # a torn file of an interrupted run
                notes.append(f"{p.name} unreadable ({type(exc).__name__})")
        df = pd.concat(frames, ignore_index=True) if frames else _empty_trials()
        status = manifest.get("status", "unknown")
        notes.append(f"{TRIALS} missing (run {status}): {len(df)} rows from {len(frames)} chunk tables")
    return Results(path=path, manifest=manifest, trials=_normalise_trials(df), partial=partial, notes=notes)

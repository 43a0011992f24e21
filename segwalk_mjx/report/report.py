"""``segwalk report DIR``: figures and ``report.md`` of a results directory.

:func:`write_report` reads ``DIR/manifest.json``, ``DIR/trials.parquet`` (or, for an unfinished
run, the chunk tables under ``DIR/chunks/``), the per-case Phasers under ``DIR/phasers/`` and the
kept time series under ``DIR/timeseries/``, writes the figures of :mod:`.figures` as PNG and
PDF under ``DIR/figures/`` and ``DIR/report.md`` embedding them, each with a caption and a table
of the numbers behind it.

Choices (documented in the report too):

* *Reference case* of a (robot length, terrain) pair: when a sweep varies controller
  parameters over a grid, Figs. 1 and 2 use the case whose parameters are closest to the
  Table I defaults (``ControllerParams()``), so they show the paper's setting; Fig. 3 pools
  every case.
* Phases of saved time series come from the case's saved Phaser (also for thinned series,
  ``timeseries_every > 1``: evaluating a Phaser at half its training rate changed the even/odd
  difference of a 3-segment trial by 0.007 rad on average). If none was saved (a failed fit),
  a Phaser is fitted on the case's saved time series; if that fails too, the case has no
  phase traces.
* Diverged trials are left out of the phase traces, of the representative trials and of the
  distributions (they are counted in every table).
* *Representative trial* (Fig. 2): among the reference case's saved, non-diverged trials, the
  successful ones (else those that did not fall, else any), the one whose speed is closest to
  their median speed.
* *Success*: phase-locked (finite ``lock_time_periods``), did not fall, did not diverge; rates
  carry 95% Wilson score intervals.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd

from segwalk_mjx.report import figures as F

FIGURES_DIR = "figures"
REPORT_NAME = "report.md"
METRIC_DEFAULTS = {
    "calibration_trials": 8,
    "phaser_order": 6,
    "transient_s": 2.0,
    "lock_threshold_rad": 0.3,
    "hold_periods": 3.0,
    "steady_periods": 3.0,
}
SYNC_TERRAINS = ("flat", "rough")  # Fig. 1 as in the paper; any terrain if neither is present


def _param_names() -> tuple[str, ...]:
    from segwalk_mjx.control.params import PARAM_NAMES

    return tuple(PARAM_NAMES)


def _param_defaults() -> dict[str, float]:
    from segwalk_mjx.control.params import ControllerParams

    return {k: float(v) for k, v in ControllerParams()._asdict().items()}


# ----------------------------------------------------------------------------------------------
# Loading.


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
    def metrics(self) -> dict:
        resolved = (self.manifest.get("sweep") or {}).get("metrics") or {}
        return {**METRIC_DEFAULTS, **{k: v for k, v in resolved.items() if v is not None}}

    @property
    def timeseries_every(self) -> int:
        return int(((self.manifest.get("sweep") or {}).get("output") or {}).get("timeseries_every", 1) or 1)

    def timeseries_ids(self) -> list[int]:
        """Trial ids with a saved time series."""
        folder = self.path / "timeseries"
        ids = []
        for p in sorted(folder.glob("trial_*.npz")) if folder.is_dir() else []:
            try:
                ids.append(int(p.stem.split("_", 1)[1]))
            except ValueError:
                continue
        return ids

    def load_timeseries(self, trial_id: int) -> dict | None:
        """The saved observation dict of one trial (None when missing or unreadable)."""
        if trial_id in self._series:
            return self._series[trial_id]
        path = self.path / "timeseries" / f"trial_{int(trial_id):06d}.npz"
        out = None
        try:
            with np.load(path, allow_pickle=False) as z:
                out = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # damaged file
            if path.exists():
                self.notes.append(f"time series {path.name} unreadable ({type(exc).__name__})")
        self._series[trial_id] = out
        return out

    def saved_phaser(self, case_id: int):
        """(Phaser or None, reason) from ``phasers/case_XXXXXX.npz``."""
        from segwalk_mjx.metrics.phaser import Phaser

        path = self.path / "phasers" / f"case_{int(case_id):06d}.npz"
        if not path.is_file():
            return None, "no saved Phaser"
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # damaged file
            return None, f"saved Phaser unreadable ({type(exc).__name__})"
        if bool(np.asarray(data.get("failed", False))):
            return None, f"Phaser fit failed in the sweep ({str(np.asarray(data.get('error', '')))[:120]})"
        try:
            return Phaser.from_dict(data), "saved Phaser"
        except (KeyError, ValueError, TypeError) as exc:
            return None, f"saved Phaser invalid ({type(exc).__name__})"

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
    df["terrain"] = df["terrain"].astype(str)
    df["n_segments"] = df["n_segments"].astype(np.int64)
    df["case_id"] = df["case_id"].astype(np.int64)
    for k in ("lock_time_periods", "steady_error_mean_rad", "speed_mps", "period_s"):
        df[k] = pd.to_numeric(df[k], errors="coerce").astype(np.float64)
    if "trial_id" in df:
        df = df.sort_values("trial_id", kind="stable").reset_index(drop=True)
    return df


def load_results(results_dir: str | Path) -> Results:
    """Read a results directory (complete or not) for reporting."""
    path = Path(results_dir)
    if not path.is_dir() or not any((path / name).exists() for name in ("manifest.json", "trials.parquet", "chunks")):
        from segwalk_mjx.errors import UserError

        what = "is not a directory" if not path.is_dir() else "holds no manifest.json, trials.parquet or chunks/"
        raise UserError(f"report: {path} {what}: not a segwalk results directory")
    notes = []
    try:
        manifest = json.loads((path / "manifest.json").read_text())
    except FileNotFoundError:
        manifest = {}
        notes.append("manifest.json missing")
    except (OSError, ValueError) as exc:
        manifest = {}
        notes.append(f"manifest.json unreadable ({type(exc).__name__})")
    partial = False
    trials_path = path / "trials.parquet"
    if trials_path.is_file():
        try:
            df = pd.read_parquet(trials_path)
        except Exception as exc:  # damaged: name it (`segwalk resume` rebuilds it from the chunks)
            from segwalk_mjx.errors import UserError

            raise UserError(f"report: {trials_path} is damaged ({type(exc).__name__})") from None
    else:
        partial = True
        chunks = sorted((path / "chunks").glob("chunk_*.parquet")) if (path / "chunks").is_dir() else []
        frames = []
        for p in chunks:
            try:
                frames.append(pd.read_parquet(p))
            except Exception as exc:  # a torn file of an interrupted run
                notes.append(f"{p.name} unreadable ({type(exc).__name__})")
        df = pd.concat(frames, ignore_index=True) if frames else _empty_trials()
        status = manifest.get("status", "unknown")
        notes.append(f"trials.parquet missing (run {status}): {len(df)} rows from {len(frames)} chunk tables")
    return Results(path=path, manifest=manifest, trials=_normalise_trials(df), partial=partial, notes=notes)


# ----------------------------------------------------------------------------------------------
# Cases, phasers, views.


def varied_parameters(df: pd.DataFrame) -> list[str]:
    """Controller parameters that take more than one value in the table (grid or random)."""
    out = []
    for name in _param_names():
        if name in df:
            values = pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=np.float64)
            if np.unique(values[np.isfinite(values)]).size > 1:
                out.append(name)
    return out


def reference_cases(df: pd.DataFrame) -> dict[tuple[int, str], int]:
    """``{(n_segments, terrain): case_id}`` of the case closest to the Table I defaults."""
    defaults = _param_defaults()
    params = [p for p in varied_parameters(df) if p in defaults]
    out = {}
    if len(df) == 0:
        return out
    spans = {}
    for p in params:
        values = df[p].to_numpy(dtype=np.float64)
        span = np.nanmax(values) - np.nanmin(values)
        spans[p] = span if span > 0 else 1.0
    for (n, terrain), group in df.groupby(["n_segments", "terrain"], sort=False):
        best, best_d = None, math.inf
        for case_id, rows in group.groupby("case_id"):
            d = sum(abs(float(rows[p].median()) - defaults[p]) / spans[p] for p in params)
            if d < best_d - 1e-12:
                best, best_d = int(case_id), d
        if best is not None:
            out[(int(n), str(terrain))] = best
    return out


def case_phaser(results: Results, case_id: int, series: list[dict] | None = None):
    """(Phaser or None, how it was obtained) for a case; see the module docstring."""
    if case_id in results._phasers:
        return results._phasers[case_id]
    phaser, reason = results.saved_phaser(case_id)
    if phaser is None:
        usable = [s for s in (series or []) if s is not None]
        if usable:
            from segwalk_mjx.metrics.gait import fit_phaser_from_obs

            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    phaser = fit_phaser_from_obs(usable, order=int(results.metrics["phaser_order"]))
                reason = f"fitted on {len(usable)} saved time series ({reason})"
            except Exception as exc:
                reason = f"{reason}; fit on saved time series failed ({type(exc).__name__})"
    results._phasers[case_id] = (phaser, reason)
    return phaser, reason


def case_views(results: Results, case_id: int) -> tuple[list[F.TrialView], dict]:
    """TrialViews of the saved, non-diverged trials of a case, and counts for the captions."""
    rows = results.case_rows(case_id).set_index("trial_id", drop=False) if len(results.trials) else None
    ids = [t for t in results.timeseries_ids() if rows is not None and t in rows.index]
    series = {t: results.load_timeseries(t) for t in ids}
    series = {t: s for t, s in series.items() if s is not None}
    diverged = {
        t
        for t, s in series.items()
        if bool(rows.loc[t, "diverged"]) or bool(np.asarray(s.get("diverged_series", s.get("diverged", False))).any())
    }
    good = {t: s for t, s in series.items() if t not in diverged}
    phaser, source = case_phaser(results, case_id, list(good.values())) if good else (None, "no usable time series")
    transient = float(results.metrics["transient_s"])
    views = []
    for t, s in good.items():
        try:
            views.append(F.trial_view(s, phaser, period=float(rows.loc[t, "period_s"]), transient_s=transient))
        except Exception as exc:  # a malformed file should not stop the report
            results.notes.append(f"trial {t}: time series not usable ({type(exc).__name__}: {exc})"[:200])
    info = {"saved": len(series), "diverged": len(diverged), "usable": len(views), "phase_source": source}
    return views, info


def representative_view(results: Results, views: list[F.TrialView]) -> F.TrialView | None:
    """The representative trial of a case (see the module docstring)."""
    if not views:
        return None
    rows = results.trials.set_index("trial_id", drop=False)
    ok = F.success_mask(rows)
    ok = pd.Series(ok, index=rows.index)
    pools = (
        [v for v in views if ok.get(v.trial_id, False)],
        [v for v in views if not bool(rows.loc[v.trial_id, "fell"])],
        views,
    )
    pool = next(p for p in pools if p)
    speeds = np.array([float(rows.loc[v.trial_id, "speed_mps"]) for v in pool])
    if not np.isfinite(speeds).any():
        return pool[0]
    target = np.nanmedian(speeds)
    return pool[int(np.nanargmin(np.abs(speeds - target)))]


# ----------------------------------------------------------------------------------------------
# Tables.


def _fmt(x, digits: int = 3) -> str:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not np.isfinite(x):
        return "-"
    return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.3e}"


def _md_table(headers: list[str], rows: list[list]) -> str:
    if not rows:
        return "_(no rows)_\n"
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(" --- " for _ in headers) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(lines) + "\n"


def _median(values) -> float:
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else math.nan


def _quantile_text(values, digits: int = 3) -> str:
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if not x.size:
        return "-"
    q25, q50, q75 = np.quantile(x, [0.25, 0.5, 0.75])
    return f"{_fmt(q50, digits)} [{_fmt(q25, digits)}, {_fmt(q75, digits)}]"


def outcome_table(df: pd.DataFrame) -> pd.DataFrame:
    """One row per (terrain, n_segments): counts, success rate with Wilson CI, medians."""
    records = []
    ok = F.success_mask(df)
    for terrain, n in F._groups(df):
        sel = ((df["terrain"] == terrain) & (df["n_segments"] == n)).to_numpy()
        sub = df[sel]
        alive = sub[~sub["diverged"]]
        total = int(sel.sum())
        k = int(ok[sel].sum())
        low, high = F.wilson_interval(k, total)
        records.append(
            {
                "terrain": terrain,
                "n_segments": int(n),
                "n": total,
                "cases": int(sub["case_id"].nunique()),
                "success": k,
                "success_rate": k / total if total else math.nan,
                "success_low": low,
                "success_high": high,
                "locked": int(np.isfinite(sub["lock_time_periods"].to_numpy(np.float64)).sum()),
                "lock_median": _median(alive["lock_time_periods"]),
                "steady_error_median": _median(alive["steady_error_mean_rad"]),
                "speed_median": _median(alive["speed_mps"]),
                "period_median": _median(alive["period_s"]),
                "fell": int(sub["fell"].sum()),
                "diverged": int(sub["diverged"].sum()),
            }
        )
    return pd.DataFrame.from_records(records)


# ----------------------------------------------------------------------------------------------
# The report.


def _header(results: Results) -> str:
    m = results.manifest
    sweep = m.get("sweep") or {}
    s = sweep.get("sweep") or {}
    device = m.get("device") or {}
    counts = m.get("counts") or {}
    versions = m.get("versions") or {}
    git = m.get("git") or {}
    res = m.get("results") or {}
    df = results.trials
    metrics = results.metrics
    partial = " (partial: rows from chunk tables)" if results.partial else ""
    cases = counts.get("cases", df["case_id"].nunique())
    if len(df):
        segments = sorted(int(x) for x in df["n_segments"].unique())
        terrains = ", ".join(F.ordered_terrains(df["terrain"].unique()))
    else:
        segments = (sweep.get("robot") or {}).get("segments")
        terrains = ", ".join((sweep.get("terrain") or {}).get("kinds", []))
    device_text = (
        f"{device.get('platform', '?')} ({device.get('device_kind', '?')}, {device.get('device_count', '?')} device(s))"
    )
    run_time = (
        f"{_fmt(m.get('wall_s', math.nan), 4)} s over {len(m.get('sessions', []))} session(s); "
        f"{m.get('start_time', '?')} to {m.get('end_time', '?')}"
    )
    outcomes = " / ".join(
        str(res.get(key, fallback))
        for key, fallback in (
            ("diverged", int(df["diverged"].sum())),
            ("fell", int(df["fell"].sum())),
            ("locked", int(np.isfinite(df["lock_time_periods"]).sum())),
        )
    )
    code = (
        f"git {str(git.get('commit') or '?')[:12]}{' (dirty)' if git.get('dirty') else ''}; "
        f"jax {versions.get('jax', '?')}, mujoco-mjx {versions.get('mujoco-mjx', '?')}"
    )
    metric_text = (
        f"lock threshold {metrics['lock_threshold_rad']} rad held {metrics['hold_periods']} periods; steady error "
        f"over the last {metrics['steady_periods']} periods; transient {metrics['transient_s']} s"
    )
    lines = [
        f"# Sweep report: {m.get('name', results.path.name)}",
        "",
        f"{s.get('description', '')}".strip(),
        "",
        "| fact | value |",
        "| --- | --- |",
        f"| results directory | `{results.path}` |",
        f"| status | {m.get('status', 'unknown')}{partial} |",
        f"| trials in table | {len(df)} of {counts.get('trials', '?')} ({cases} cases) |",
        f"| segments | {segments} |",
        f"| terrains | {terrains} |",
        f"| duration per trial | {_fmt(s.get('duration_s', math.nan))} s"
        + "".join(f", {k} {_fmt(v)} s" for k, v in ((sweep.get("terrain") or {}).get("duration_s") or {}).items())
        + " |",
        *[
            f"| parameters on {terrain} | "
            + ", ".join(f"{k} = {_fmt(v)}" for k, v in values.items())
            + " (terrain.params; every other terrain: [params]) |"
            for terrain, values in ((sweep.get("terrain") or {}).get("params") or {}).items()
        ],
        f"| seed | {m.get('seed', s.get('seed', '?'))} |",
        f"| device | {device_text} |",
        f"| run time | {run_time} |",
        f"| diverged / fell / locked | {outcomes} |",
        f"| code | {code} |",
        f"| metrics | {metric_text} |",
        "",
    ]
    if results.notes:
        lines += ["Loading notes:", ""] + [f"- {n}" for n in results.notes] + [""]
    return "\n".join(lines)


def _figure_md(stem: str, caption: str) -> str:
    return f"![{stem}]({FIGURES_DIR}/{stem}.png)\n\n*{caption}* ([PDF]({FIGURES_DIR}/{stem}.pdf))\n"


def _sync_section(results: Results, figdir: Path, refs: dict) -> str:
    df = results.trials
    present = {t for _, t in refs}
    wanted = [t for t in SYNC_TERRAINS if t in present] or F.ordered_terrains(present)
    views_by_n: dict[int, dict[str, list]] = {}
    rows = []
    threshold = float(results.metrics["lock_threshold_rad"])
    for (n, terrain), case_id in sorted(
        refs.items(), key=lambda kv: (kv[0][0], F.ordered_terrains(present).index(kv[0][1]))
    ):
        if terrain not in wanted:
            continue
        views, info = case_views(results, case_id)
        phased = [v for v in views if v.error is not None and np.isfinite(v.period)]
        views_by_n.setdefault(n, {})[terrain] = phased
        grid = np.array([1.0, 2.0, 4.0])
        _, (_, q50, _), _ = F.error_band(phased, grid=grid) if phased else (grid, np.full((3, 3), np.nan), None)
        q50 = np.concatenate([[_median([v.error[0] for v in phased])], q50])  # first sample, then 1, 2, 4 T
        at2 = [np.interp(2.0, v.periods, v.error) for v in phased if v.periods[-1] >= 2.0]
        locks = df.set_index("trial_id").loc[[v.trial_id for v in phased], "lock_time_periods"] if phased else []
        rows.append(
            [
                n,
                terrain,
                case_id,
                info["saved"],
                info["diverged"],
                len(phased),
                info["phase_source"],
                _fmt(q50[0]),
                _fmt(q50[1]),
                _fmt(q50[2]),
                _fmt(q50[3]),
                f"{sum(a < threshold for a in at2)}/{len(at2)}" if at2 else "-",
                _quantile_text(locks),
            ]
        )
    fig = F.synchronisation_figure(views_by_n, lock_threshold_rad=threshold)
    F.save_figure(fig, figdir, "fig1_synchronisation")
    n_traces = sum(len(v) for d in views_by_n.values() for v in d.values())
    caption = (
        f"Fig. 1. Phase error |wrap(even/odd phase difference - pi)| (rad) against time in gait periods from random "
        f"initial phases, terrains {', '.join(wanted) or 'none'}; one panel per robot length "
        f"({', '.join(str(n) for n in sorted(views_by_n)) or 'none'} segments). Thick: median over "
        f"{n_traces} trials with saved time series (reference case of each terrain); band: 10-90%; thin: individual "
        f"trials; dotted: lock threshold {threshold} rad."
    )
    table = _md_table(
        [
            "segments",
            "terrain",
            "case",
            "saved series",
            "diverged",
            "traces",
            "phase from",
            "median error, first sample",
            "t=1 T",
            "t=2 T",
            "t=4 T",
            "below threshold at 2 T",
            "lock time (periods) median [IQR]",
        ],
        rows,
    )
    return "\n".join(["## 1. Synchronisation", "", _figure_md("fig1_synchronisation", caption), table])


def _terrain_section(results: Results, figdir: Path, refs: dict) -> str:
    df = results.trials.set_index("trial_id", drop=False)
    parts = ["## 2. Terrain robustness", ""]
    rows = []
    for n in sorted({n for n, _ in refs}):
        views, notes = {}, {}
        for terrain in F.ordered_terrains(t for m, t in refs if m == n):
            case_id = refs[(n, terrain)]
            case_list, info = case_views(results, case_id)
            rep = representative_view(results, case_list)
            views[terrain] = rep
            total = int((df["case_id"] == case_id).sum())
            if rep is None:
                notes[terrain] = (
                    f"no usable trial:\n{info['saved']} saved, {info['diverged']} diverged\n(of {total} trials)"
                )
                rows.append(
                    [
                        n,
                        terrain,
                        case_id,
                        "-",
                        "-",
                        "-",
                        "-",
                        "-",
                        "-",
                        "-",
                        "-",
                        f"{info['saved']} saved, {info['diverged']} diverged",
                    ]
                )
                continue
            r = df.loc[rep.trial_id]
            steady = rep.time >= float(results.metrics["transient_s"])
            floating = terrain == "floating"
            rows.append(
                [
                    n,
                    terrain,
                    case_id,
                    rep.trial_id,
                    _fmt(r["speed_mps"]),
                    _fmt(r["lock_time_periods"]),
                    _fmt(r["steady_error_mean_rad"]),
                    _fmt(r.get("steady_phase_difference_rad", math.nan)),
                    "-"
                    if floating
                    else f"{_fmt(np.nanmean(rep.height[steady]))} +- {_fmt(np.nanstd(rep.height[steady]))}",
                    "-" if floating else _fmt(np.nanmax(np.abs(rep.pitch[steady])) if steady.any() else math.nan),
                    "-" if floating else _fmt(np.nanmax(np.abs(rep.roll[steady])) if steady.any() else math.nan),
                    f"fell {bool(r['fell'])}; {info['usable']} usable of {info['saved']} saved",
                ]
            )
        stem = f"fig2_terrain_{n}seg"
        fig = F.terrain_panels_figure(n, views, notes)
        F.save_figure(fig, figdir, stem)
        caption = (
            f"Fig. 2 ({n} segments). One representative trial per terrain ({', '.join(views)}): side (x-z) and top "
            f"(x-y) views of the body origin O_G (black) and the feet (blue left, orange right), the even/odd phase "
            f"difference (rad, pi dashed), body height (m), pitch and roll (rad) over time; posture omitted for "
            f"floating. Representative: the saved successful trial with the median speed."
        )
        parts.append(_figure_md(stem, caption))
    parts.append(
        _md_table(
            [
                "segments",
                "terrain",
                "case",
                "trial",
                "speed (m/s)",
                "lock time (periods)",
                "steady error (rad)",
                "steady phase diff (rad)",
                "height after transient (m)",
                "max abs pitch (rad)",
                "max abs roll (rad)",
                "note",
            ],
            rows,
        )
    )
    return "\n".join(parts)


def _distribution_section(results: Results, figdir: Path) -> str:
    df = results.trials
    fig = F.distributions_figure(df)
    F.save_figure(fig, figdir, "fig3a_distributions")
    rows = []
    for terrain, n in F._groups(df):
        sub = df[(df["terrain"] == terrain) & (df["n_segments"] == n) & ~df["diverged"]]
        total = int(((df["terrain"] == terrain) & (df["n_segments"] == n)).sum())
        lock = sub["lock_time_periods"].to_numpy(np.float64)
        err = sub["steady_error_mean_rad"].to_numpy(np.float64)
        rows.append(
            [
                terrain,
                n,
                total,
                int(np.isfinite(lock).sum()),
                _quantile_text(lock),
                _fmt(np.nanquantile(lock, 0.9)) if np.isfinite(lock).any() else "-",
                _quantile_text(err),
                _fmt(np.nanquantile(err, 0.9)) if np.isfinite(err).any() else "-",
                _quantile_text(sub["speed_mps"]),
            ]
        )
    caption = (
        f"Fig. 3a. Distributions over all {len(df)} trials (diverged ones left out) of the lock time (gait periods; "
        f"locked trials only, counts under each box) and of the mean steady-state phase error (rad, last "
        f"{results.metrics['steady_periods']} periods), per terrain and robot length; boxes: quartiles, "
        "whiskers 1.5 IQR."
    )
    table = _md_table(
        [
            "terrain",
            "segments",
            "n",
            "locked",
            "lock time median [IQR]",
            "lock time p90",
            "steady error median [IQR] (rad)",
            "steady error p90",
            "speed median [IQR] (m/s)",
        ],
        rows,
    )
    return "\n".join(
        [
            "## 3. Beyond the paper's 20 trials",
            "",
            "### 3a. Lock time and steady-state error",
            "",
            _figure_md("fig3a_distributions", caption),
            table,
        ]
    )


def _success_section(results: Results, figdir: Path) -> str:
    df = results.trials
    fig = F.success_figure(df)
    F.save_figure(fig, figdir, "fig3b_success")
    table = outcome_table(df)
    rows = [
        [
            r.terrain,
            r.n_segments,
            r.n,
            r.cases,
            f"{r.success}/{r.n} = {_fmt(r.success_rate)} [{_fmt(r.success_low)}, {_fmt(r.success_high)}]",
            r.locked,
            _fmt(r.lock_median),
            _fmt(r.steady_error_median),
            _fmt(r.speed_median),
            _fmt(r.period_median),
            r.fell,
            r.diverged,
        ]
        for r in table.itertuples()
    ]
    overall = F.success_mask(df)
    caption = (
        f"Fig. 3b. Success rate (phase-locked, did not fall, did not diverge, traversed) per terrain and robot "
        f"length with 95% Wilson intervals (bars); hollow circles: share that did not fall or diverge. Overall "
        f"{int(overall.sum())}/{len(df)} trials succeeded."
    )
    md = _md_table(
        [
            "terrain",
            "segments",
            "n",
            "cases",
            "success [95% Wilson]",
            "locked",
            "median lock time (periods)",
            "median steady error (rad)",
            "median speed (m/s)",
            "median period (s)",
            "fell",
            "diverged",
        ],
        rows,
    )
    return "\n".join(["### 3b. Success rate", "", _figure_md("fig3b_success", caption), md])


def _parameter_section(results: Results, figdir: Path) -> str:
    df = results.trials
    params = varied_parameters(df)
    head = ["### 3c. Controller parameters (Table I sweep)", ""]
    if not params:
        return "\n".join(
            head + ["No controller parameter varies in this sweep (all cases use one setting); no figure.", ""]
        )
    fig = F.parameter_figure(df, params)
    F.save_figure(fig, figdir, "fig3c_parameters")
    rows = []
    for p in params:
        for terrain, n in F._groups(df):
            sub = df[(df["terrain"] == terrain) & (df["n_segments"] == n)]
            trends = [F.parameter_trend(sub, p, c) for c in ("success", "lock_time_periods", "speed_mps")]
            for s, lk, sp in zip(*trends, strict=True):
                rows.append(
                    [
                        p,
                        terrain,
                        n,
                        _fmt(s["value"]),
                        s["n"],
                        f"{_fmt(s['stat'])} [{_fmt(s['low'])}, {_fmt(s['high'])}]",
                        f"{_fmt(lk['stat'])} [{_fmt(lk['low'])}, {_fmt(lk['high'])}] ({lk['finite']} locked)",
                        f"{_fmt(sp['stat'])} [{_fmt(sp['low'])}, {_fmt(sp['high'])}]",
                    ]
                )
    caption = (
        f"Fig. 3c. Success rate, lock time (locked trials) and speed against each varied controller parameter "
        f"({', '.join(params)}), per terrain and robot length: medians over the trials at each value (marginal over "
        f"the other varied parameters; continuous parameters in {F.CONTINUOUS_BINS} quantile bins) with bootstrap 95% "
        f"intervals of the median (success: Wilson)."
    )
    md = _md_table(
        [
            "parameter",
            "terrain",
            "segments",
            "value",
            "n",
            "success [95%]",
            "median lock time [95%]",
            "median speed m/s [95%]",
        ],
        rows,
    )
    return "\n".join(head + [_figure_md("fig3c_parameters", caption), md])


def write_report(results_dir: str | Path) -> Path:
    """Write ``DIR/figures/*.png|pdf`` and ``DIR/report.md`` for a results directory.

    Works on complete and unfinished runs, on cases whose trials all diverged or never locked,
    and without saved time series or Phasers (the affected panels say so).

    Returns:
        Path of ``report.md``.
    """
    results = load_results(results_dir)
    figdir = results.path / FIGURES_DIR
    figdir.mkdir(parents=True, exist_ok=True)
    refs = reference_cases(results.trials)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        sections = [
            _sync_section(results, figdir, refs),
            _terrain_section(results, figdir, refs),
            _distribution_section(results, figdir),
            _success_section(results, figdir),
            _parameter_section(results, figdir),
        ]
    methods = (
        "Methods: phases from the case's Phaser on the paper's 7-D per-segment signal; Figs. 1-2 use per (robot "
        "length, terrain) the case closest to the Table I defaults; diverged trials are left out of traces and "
        "distributions but counted in every table; success = locked and not fell and not diverged and traversed "
        "(the body ended past the hill or the stairs), with 95% Wilson intervals."
    )
    if varied_parameters(results.trials):
        ref_text = ", ".join(f"{n} seg {t}: case {c}" for (n, t), c in sorted(refs.items()))
        methods += f" Reference cases: {ref_text}."
    text = "\n".join([_header(results), methods, "", *sections])  # header last: it lists the notes
    out = results.path / REPORT_NAME
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(text)
    tmp.replace(out)
    return out

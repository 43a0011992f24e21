"""Which cases and trials the report shows, and their phases.

* *Reference case* of a (robot length, terrain) pair (:func:`reference_cases`): the case whose
  controller parameters are closest to the Table I defaults.
* Phases of a case's saved time series (:func:`case_phaser`): its saved Phaser, else one fitted
  on those time series.
* *Representative trial* (:func:`representative_view`): among a case's saved, non-diverged
  trials, the successful ones (else those that did not fall, else any), the one whose speed is
  closest to their median speed.

The reasons for these choices are in :mod:`.report`'s docstring.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd

from segwalk_mjx.report.results import Results
from segwalk_mjx.report.stats import success_mask
from segwalk_mjx.report.trial_view import TrialView, trial_view


def _param_names() -> tuple[str, ...]:
    from segwalk_mjx.control.params import PARAM_NAMES

    return tuple(PARAM_NAMES)


def _param_defaults() -> dict[str, float]:
    from segwalk_mjx.control.params import ControllerParams

    return {k: float(v) for k, v in ControllerParams()._asdict().items()}


def varied_parameters(df: pd.DataFrame) -> list[str]:
    """Controller parameters that take more than one value within one robot length and terrain
    (grid or random). A per-terrain setting (``terrain.params``) is a property of its terrain,
    confounded with it, so it is not "varied"."""
    out = []
    groups = [df] if not {"n_segments", "terrain"} <= set(df) else [g for _, g in df.groupby(["n_segments", "terrain"])]
    for name in _param_names():
        if name in df:
            for g in groups:
                values = pd.to_numeric(g[name], errors="coerce").to_numpy(dtype=np.float64)
                if np.unique(values[np.isfinite(values)]).size > 1:
                    out.append(name)
                    break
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


def case_views(results: Results, case_id: int) -> tuple[list[TrialView], dict]:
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
            views.append(trial_view(s, phaser, period=float(rows.loc[t, "period_s"]), transient_s=transient))
        except Exception as exc:  # a malformed file should not stop the report
            results.notes.append(f"trial {t}: time series not usable ({type(exc).__name__}: {exc})"[:200])
    info = {"saved": len(series), "diverged": len(diverged), "usable": len(views), "phase_source": source}
    return views, info


def representative_view(results: Results, views: list[TrialView]) -> TrialView | None:
    """The representative trial of a case (see the module docstring)."""
    if not views:
        return None
    rows = results.trials.set_index("trial_id", drop=False)
    ok = success_mask(rows)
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

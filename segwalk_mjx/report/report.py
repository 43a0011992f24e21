"""``segwalk report DIR``: figures and ``report.md`` of a results directory.

:func:`write_report` reads ``DIR/manifest.json``, ``DIR/trials.parquet`` (or, for an unfinished
run, the chunk tables under ``DIR/chunks/``), the per-case Phasers under ``DIR/phasers/`` and the
kept time series under ``DIR/timeseries/``, writes the figures of :mod:`.figures` as PNG and
PDF under ``DIR/figures/`` and ``DIR/report.md`` embedding them, each with a caption and a table
of the numbers behind it; sections 3d-3f (robot length, terrain difficulty, parameter maps) are
:mod:`.maps`'. Loading is :mod:`.results`, the choice of cases and trials
:mod:`.cases`, the number formatting and outcome table :mod:`.tables`; their public names are
importable from here as before.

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

import math
import warnings
from pathlib import Path

import numpy as np

from segwalk_mjx.metrics.defaults import METRIC_DEFAULTS  # noqa: F401  (re-exported: its old home)
from segwalk_mjx.report import figures as F
from segwalk_mjx.report import maps
from segwalk_mjx.report.cases import (  # noqa: F401  (re-exported: their old home)
    case_phaser,
    case_views,
    reference_cases,
    representative_view,
    varied_parameters,
)
from segwalk_mjx.report.results import Results, load_results  # noqa: F401
from segwalk_mjx.report.tables import _figure_md, _fmt, _md_table, _median, _quantile_text, cap_text, outcome_table
from segwalk_mjx.sweep.runtime import commits_text, devices_text
from segwalk_mjx.sweep.store import FIGURES, REPORT

FIGURES_DIR = FIGURES
REPORT_NAME = REPORT
SYNC_TERRAINS = ("flat", "rough")  # Fig. 1 as in the paper; any terrain if neither is present


# ----------------------------------------------------------------------------------------------
# The report.


def _header(results: Results) -> str:
    m = results.manifest
    sweep = m.get("sweep") or {}
    s = sweep.get("sweep") or {}
    device = m.get("device") or {}
    counts = m.get("counts") or {}
    versions = m.get("versions") or {}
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
    kinds = devices_text(m, results.store.read_ledger())
    device_text = f"{device.get('platform', '?')} ({kinds}, {device.get('device_count', '?')} device(s))"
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
    code = f"git {commits_text(m)}; jax {versions.get('jax', '?')}, mujoco-mjx {versions.get('mujoco-mjx', '?')}"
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
        *(
            [
                f"| contact cap | {cap_text((sweep.get('physics') or {}).get('contact_cap', '?'))} contacts per step; "
                f"{int(df['contact_cap_hit'].sum())} trials may have lost a touching contact to it "
                "(`contact_cap_hit`) |"
            ]
            if "contact_cap_hit" in df
            else []
        ),
        f"| code | {code} |",
        f"| metrics | {metric_text} |",
        "",
    ]
    if results.notes:
        lines += ["Loading notes:", ""] + [f"- {n}" for n in results.notes] + [""]
    return "\n".join(lines)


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
        f"({', '.join(str(n) for n in sorted(views_by_n)) or 'none'} segments). Thick: per terrain, median over "
        f"the reference case's trials with saved time series ({n_traces} traces in all); band: 10-90%; "
        f"thin: individual trials; dotted: lock threshold {threshold} rad."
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
        pair = sub["pair_lock_time_periods"].to_numpy(np.float64) if "pair_lock_time_periods" in sub else lock * np.nan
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
                f"{int(np.isfinite(pair).sum())}: {_quantile_text(pair)}",
                _quantile_text(sub["speed_mps"]),
            ]
        )
    caption = (
        f"Fig. 3a. Distributions over all {len(df)} trials (diverged ones left out) of the lock time (gait periods; "
        f"locked trials only, counts under each box) and of the mean steady-state phase error (rad, last "
        f"{results.metrics['steady_periods']} periods), per terrain and robot length; boxes: quartiles, "
        "whiskers 1.5 IQR. The paper's lock reads the sums of the even and of the odd segments' phasors; the "
        "stricter column holds every neighbour pair to the same rule (`pair_lock_time_periods`)."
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
            "every neighbour pair locked: n, median [IQR]",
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
            r.left_terrain,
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
            "walked off the terrain",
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
    figdir = results.store.figures_dir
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
            maps.robot_length_section(results.trials, figdir),
            maps.difficulty_section(results.trials, figdir),
            maps.maps_section(results.trials, figdir),
        ]
    methods = (
        "Methods: phases from the case's Phaser on the paper's 7-D per-segment signal; Figs. 1-2 use per (robot "
        "length, terrain) the case closest to the Table I defaults; diverged trials are left out of traces and "
        "distributions but counted in every table; success = locked and not fell and not diverged and traversed "
        "(the body ended past the hill or the stairs), with 95% Wilson intervals; a trial that walked off the "
        "terrain's grid ends, for every statistic, where it left it."
    )
    if varied_parameters(results.trials):
        ref_text = ", ".join(f"{n} seg {t}: case {c}" for (n, t), c in sorted(refs.items()))
        methods += f" Reference cases: {ref_text}."
    text = "\n".join([_header(results), methods, "", *sections])  # header last: it lists the notes
    out = results.store.report_path
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(text)
    tmp.replace(out)
    return out

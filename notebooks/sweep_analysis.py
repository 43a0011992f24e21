# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Analysing a sweep's results directory
#
# `segwalk run SWEEP.toml --out DIR` leaves in `DIR`:
#
# * `manifest.json`: the resolved sweep, versions, device, run time;
# * `trials.parquet`: one row per trial (identity, every controller parameter, gait metrics);
# * `phasers/case_XXXXXX.npz`: the Phaser fitted on each case's calibration trials;
# * `timeseries/trial_XXXXXX.npz`: the full observations of the first few trials of each case.
#
# `segwalk report DIR` turns these into `DIR/report.md` with figures; this notebook goes through
# the same data step by step, for questions the report does not answer.
#
# Set `SEGWALK_RESULTS` to the results directory (default `results/quick`, the README's first
# job); `SEGWALK_WRITE_REPORT=1` also writes the report at the end.

# %%
import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from segwalk_mjx.report import figures as F
from segwalk_mjx.report.report import (
    case_views,
    load_results,
    outcome_table,
    reference_cases,
    representative_view,
    varied_parameters,
    write_report,
)

RESULTS = Path(os.environ.get("SEGWALK_RESULTS", "results/quick"))
if not (RESULTS / "manifest.json").is_file():
    raise SystemExit(
        f"{RESULTS} is not a results directory; run `segwalk run sweeps/quick.toml --out {RESULTS}` "
        "first or set SEGWALK_RESULTS"
    )
results = load_results(RESULTS)
df = results.trials
manifest = results.manifest
print(
    f"sweep {manifest.get('name')!r}: {manifest.get('status')}, {len(df)} trials, "
    f"{df['case_id'].nunique()} cases, device {manifest.get('device', {}).get('platform')}, "
    f"{manifest.get('wall_s', float('nan')):.0f} s"
)
for note in results.notes:
    print("note:", note)

# %% [markdown]
# ## The trials table
#
# Identity columns (`trial_id`, `case_id`, `seed`, `n_segments`, `terrain`), one column per
# controller parameter, then the metrics of `segwalk_mjx.metrics.summarize_batch`. `lock_time_periods`
# is NaN for a trial that never phase-locked; `diverged` trials have NaN metrics.

# %%
df.head()

# %%
metric_columns = [
    "speed_mps",
    "period_s",
    "lock_time_periods",
    "steady_error_mean_rad",
    "height_mean_m",
    "pitch_maxabs_rad",
    "roll_maxabs_rad",
    "foot_slip_mps",
]
df.groupby(["n_segments", "terrain"])[metric_columns].median().round(3)

# %% [markdown]
# ## Outcomes per terrain and robot length
#
# A trial *succeeds* when it phase-locked, did not fall and did not diverge; the interval is the
# 95% Wilson score interval of the success rate.

# %%
outcome_table(df).round(3)

# %%
F.success_figure(df)

# %%
F.distributions_figure(df)

# %% [markdown]
# ## How soon do trials lock?
#
# The empirical distribution of the lock time, with trials that never locked counted as never
# reaching the curve's end: the curve's height at k periods is the share of all (non-diverged)
# trials locked within k periods.

# %%
fig, ax = plt.subplots(figsize=(6, 3.5))
for terrain in F.ordered_terrains(df["terrain"].unique()):
    for n in sorted(df.loc[df["terrain"] == terrain, "n_segments"].unique()):
        sub = df[(df["terrain"] == terrain) & (df["n_segments"] == n) & ~df["diverged"]]
        if not len(sub):
            continue
        lock = np.sort(sub["lock_time_periods"].to_numpy(float))
        share = np.arange(1, len(lock) + 1) / len(lock)
        finite = np.isfinite(lock)
        if finite.any():
            ax.step(
                lock[finite],
                share[finite],
                where="post",
                color=F.TERRAIN_COLORS.get(terrain, "k"),
                ls=F.TERRAIN_STYLES.get(terrain, "-"),
                label=f"{terrain}, {n} seg (n={len(sub)})",
            )
ax.set_xlabel("lock time (gait periods)")
ax.set_ylabel("share of trials locked")
ax.set_ylim(0, 1.02)
ax.grid(alpha=0.3)
if ax.get_legend_handles_labels()[0]:
    ax.legend(fontsize=7)
plt.show()

# %% [markdown]
# ## Speed against steady-state phase error
#
# Does a tighter anti-phase lock go with faster walking? One point per trial.

# %%
fig, ax = plt.subplots(figsize=(5, 3.5))
for terrain in F.ordered_terrains(df["terrain"].unique()):
    sub = df[(df["terrain"] == terrain) & ~df["diverged"]]
    ax.scatter(
        sub["steady_error_mean_rad"],
        sub["speed_mps"],
        s=10,
        alpha=0.7,
        color=F.TERRAIN_COLORS.get(terrain, "k"),
        label=terrain,
    )
ax.set_xlabel("steady-state phase error (rad)")
ax.set_ylabel("speed (m/s)")
ax.grid(alpha=0.3)
ax.legend(fontsize=7)
plt.show()

# %% [markdown]
# ## Phase traces from the saved time series
#
# Per (robot length, terrain) the reference case (closest to the Table I defaults when the sweep
# varies parameters). `case_views` loads the case's saved trials, evaluates its Phaser and
# returns one `TrialView` per non-diverged trial.

# %%
refs = reference_cases(df)
views_by_n, info_rows = {}, []
for (n, terrain), case_id in sorted(refs.items()):
    views, info = case_views(results, case_id)
    views_by_n.setdefault(n, {})[terrain] = views
    info_rows.append({"segments": n, "terrain": terrain, "case": case_id, **info})
pd.DataFrame(info_rows)

# %%
F.synchronisation_figure(views_by_n, lock_threshold_rad=results.metrics["lock_threshold_rad"])

# %% [markdown]
# ## One representative trial per terrain
#
# The saved successful trial whose speed is closest to the median (falling back to trials that
# did not fall, then to any non-diverged one).

# %%
figs = {}
for n, per_terrain in views_by_n.items():
    reps = {terrain: representative_view(results, views) for terrain, views in per_terrain.items()}
    figs[n] = F.terrain_panels_figure(n, reps)
    print(n, "segments:", {t: (v.trial_id if v is not None else None) for t, v in reps.items()})
figs[min(figs)] if figs else None

# %% [markdown]
# ## Controller parameters
#
# When the sweep varies controller parameters (a grid like `sweeps/table1.toml`, or values
# drawn per trial), success, lock time and speed against each of them, marginal over the others.

# %%
params = varied_parameters(df)
print("varied parameters:", params or "none")
if params:
    trend = pd.DataFrame(F.parameter_trend(df[df["terrain"] == df["terrain"].iloc[0]], params[0], "speed_mps"))
    print(trend.round(3))
F.parameter_figure(df, params)

# %% [markdown]
# ## The report
#
# `write_report(DIR)` (or `segwalk report DIR`) writes all of the above as `DIR/report.md` and
# `DIR/figures/*.png|pdf`.

# %%
if os.environ.get("SEGWALK_WRITE_REPORT", "0") == "1":
    path = write_report(RESULTS)
    print("wrote", path)
    print(path.read_text()[:1500])

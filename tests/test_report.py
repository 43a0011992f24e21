"""``segwalk report`` (``write_report``) on a real tiny results directory, and its statistics.

The tiny sweep (built once per test session by :func:`build_tiny_results`, also used by
``test_notebooks.py``): 3 segments, flat and rough, delta_phi in {0.5, 0.6} (so a Table-I style
parameter figure is drawn), 2 trials per case, 6 s, chunks of 4 trials. The two trials of the rough / delta_phi = 0.6
case start with NaN velocities (the engine's testing hook), so that case is all diverged with NaN
metrics and a failed Phaser; it is also the rough reference case (closest to Table I defaults),
so the "no usable trial" paths of Figs. 1 and 2 run. Rough trials use T_rise = 0.12 s
(``terrain.params``), which the report's header names. Two rollouts of 4 trials: one compile,
shared with the tour notebook's test through a session JAX compilation cache.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from segwalk_mjx.report import figures as F
from segwalk_mjx.report.report import load_results, outcome_table, reference_cases, varied_parameters, write_report

TINY_SWEEP_TOML = """
[sweep]
name = "tiny"
seed = 3
trials = 2
chunk_size = 4
duration_s = 6.0

[robot]
segments = [3]

[terrain]
kinds = ["flat", "rough"]
params = { rough = { t_rise = 0.12 } }

[params]
delta_phi = [0.5, 0.6]

[metrics]
calibration_trials = 2
transient_s = 1.0
hold_periods = 1.0
steady_periods = 1.0

[output]
timeseries_trials = 2
"""
TINY_SHAPE = {"segments": 3, "batch": 4, "seconds": 6.0}  # the tour notebook test uses the same shape
ALL_DIVERGED_TRIALS = (6, 7)  # case 3: rough, delta_phi = 0.6
_CACHE: dict = {}


def shared_cache_dir(tmp_path_factory) -> Path:
    """A JAX compilation cache shared by this session's subprocesses (the tiny sweep and the tour
    notebook compile the same rollout shape, so the second one loads it)."""
    if "cache" not in _CACHE:
        _CACHE["cache"] = tmp_path_factory.mktemp("jax_cache")
    return _CACHE["cache"]


def subprocess_env(tmp_path_factory) -> dict:
    env = dict(os.environ)
    env.update(JAX_PLATFORMS="cpu", MPLBACKEND="Agg", SEGWALK_CACHE_DIR=str(shared_cache_dir(tmp_path_factory)))
    return env


def build_tiny_results(tmp_path_factory) -> Path:
    """Run the tiny sweep once per test session with ``segwalk run`` (a subprocess: a fresh JAX
    that uses the shared compilation cache) and return its results directory."""
    if "path" not in _CACHE:
        root = tmp_path_factory.mktemp("tiny_sweep")
        toml = root / "tiny.toml"
        toml.write_text(TINY_SWEEP_TOML)
        out = root / "results"
        cmd = [
            sys.executable,
            "-m",
            "segwalk_mjx.cli",
            "run",
            str(toml),
            "--out",
            str(out),
            "--no-progress",
            "--nan-trials",
            ",".join(str(t) for t in ALL_DIVERGED_TRIALS),
        ]
        proc = subprocess.run(
            cmd, cwd=root, env=subprocess_env(tmp_path_factory), capture_output=True, text=True, timeout=600
        )
        assert proc.returncode == 0, proc.stdout + proc.stderr
        _CACHE["path"] = out
    return _CACHE["path"]


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory) -> Path:
    return build_tiny_results(tmp_path_factory)


@pytest.fixture(scope="module")
def reported(tiny_dir, tmp_path_factory) -> Path:
    """A copy of the tiny results with its report written (the original stays pristine)."""
    copy = tmp_path_factory.mktemp("reported") / "results"
    shutil.copytree(tiny_dir, copy)
    write_report(copy)
    return copy


def _check_figure_files(results: Path, stems) -> None:
    for stem in stems:
        png = results / "figures" / f"{stem}.png"
        pdf = results / "figures" / f"{stem}.pdf"
        assert png.is_file() and png.stat().st_size > 2000, png
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
        assert pdf.is_file() and pdf.stat().st_size > 1000, pdf
        assert pdf.read_bytes()[:5] == b"%PDF-", pdf


def _referenced(report: str) -> set[str]:
    return set(re.findall(r"\((figures/[^)]+\.(?:png|pdf))\)", report))


def test_tiny_sweep_has_the_cases_the_report_tests_need(tiny_dir):
    df = pd.read_parquet(tiny_dir / "trials.parquet")
    assert len(df) == 8 and sorted(df["terrain"].unique()) == ["flat", "rough"]
    assert df.loc[df["trial_id"].isin(ALL_DIVERGED_TRIALS), "diverged"].all()
    assert not df.loc[~df["trial_id"].isin(ALL_DIVERGED_TRIALS), "diverged"].any()
    assert len(list((tiny_dir / "timeseries").glob("trial_*.npz"))) == 8
    assert set(df.loc[df["terrain"] == "rough", "t_rise"]) == {0.12}  # terrain.params reaches the trials
    assert set(df.loc[df["terrain"] == "flat", "t_rise"]) == {0.1}


def test_report_writes_every_figure_and_references_it(reported):
    report = (reported / "report.md").read_text()
    stems = ["fig1_synchronisation", "fig2_terrain_3seg", "fig3a_distributions", "fig3b_success", "fig3c_parameters"]
    _check_figure_files(reported, stems)
    on_disk = {f"figures/{p.name}" for p in (reported / "figures").iterdir()}
    assert _referenced(report) == on_disk, (sorted(_referenced(report)), sorted(on_disk))
    manifest = json.loads((reported / "manifest.json").read_text())
    assert "# Sweep report: tiny" in report
    assert "| trials in table | 8 of 8 (4 cases) |" in report
    assert f"| device | {manifest['device']['platform']}" in report
    for section in ("## 1. Synchronisation", "## 2. Terrain robustness", "### 3a.", "### 3b.", "### 3c."):
        assert section in report
    assert "delta_phi" in report
    assert "| parameters on rough | t_rise = 0.12 (terrain.params; every other terrain: [params]) |" in report


def test_report_tables_match_the_trials_table(reported):
    df = load_results(reported).trials
    table = outcome_table(df).set_index("terrain")
    report = (reported / "report.md").read_text()
    for terrain in ("flat", "rough"):
        sub = df[df["terrain"] == terrain]
        row = table.loc[terrain]
        assert row["n"] == len(sub) == 4
        assert row["diverged"] == int(sub["diverged"].sum())
        assert row["fell"] == int(sub["fell"].sum())
        success = int(F.success_mask(sub).sum())
        assert row["success"] == success
        assert f"| {terrain} | 3 | 4 | 2 | {success}/4 = " in report
    assert table.loc["rough", "diverged"] == 2


def test_all_diverged_reference_case_is_reported_not_plotted(reported):
    df = load_results(reported).trials
    refs = reference_cases(df)
    assert refs == {(3, "flat"): 1, (3, "rough"): 3}  # delta_phi = 0.6 is the Table I default
    report = (reported / "report.md").read_text()
    # Fig. 1 row of the rough reference case: 2 saved series, 2 diverged, 0 traces.
    assert re.search(r"\| 3 \| rough \| 3 \| 2 \| 2 \| 0 \|", report), report
    # Fig. 2 row: no representative trial.
    assert "| 3 | rough | 3 | - |" in report
    assert "2 saved, 2 diverged" in report


def test_nan_lock_times_and_missing_phasers(tiny_dir, tmp_path):
    """Every lock time NaN, no saved Phaser (refit from the saved time series)."""
    copy = tmp_path / "results"
    shutil.copytree(tiny_dir, copy)
    df = pd.read_parquet(copy / "trials.parquet")
    df["lock_time_periods"] = np.nan
    df.to_parquet(copy / "trials.parquet", index=False)
    shutil.rmtree(copy / "phasers")
    out = write_report(copy)
    report = out.read_text()
    _check_figure_files(copy, ["fig1_synchronisation", "fig2_terrain_3seg", "fig3a_distributions", "fig3b_success"])
    assert "0/4 = 0 [0, " in report  # no success anywhere
    assert "fitted on 2 saved time series" in report
    assert _referenced(report) == {f"figures/{p.name}" for p in (copy / "figures").iterdir()}


def test_unfinished_run_without_time_series(tiny_dir, tmp_path):
    """No trials.parquet (rows from the chunk tables) and no time series: tables still, empty panels."""
    copy = tmp_path / "results"
    shutil.copytree(tiny_dir, copy)
    (copy / "trials.parquet").unlink()
    shutil.rmtree(copy / "timeseries")
    results = load_results(copy)
    assert results.partial and len(results.trials) == 8
    report = write_report(copy).read_text()
    assert "trials.parquet missing" in report
    assert "| trials in table | 8 of 8" in report
    _check_figure_files(copy, ["fig1_synchronisation", "fig2_terrain_3seg", "fig3b_success"])


def test_empty_results_directory(tmp_path):
    (tmp_path / "manifest.json").write_text(json.dumps({"name": "empty", "status": "running"}))
    report = write_report(tmp_path).read_text()
    assert "# Sweep report: empty" in report
    assert _referenced(report) == {f"figures/{p.name}" for p in (tmp_path / "figures").iterdir()}


# ---- statistics --------------------------------------------------------------------------------


def test_wilson_interval_known_values():
    low, high = F.wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-4)
    low, high = F.wilson_interval(10, 10)
    assert high == 1.0 and low == pytest.approx(0.7225, abs=1e-4)
    low, high = F.wilson_interval(5, 10)
    assert (low, high) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    assert all(np.isnan(F.wilson_interval(0, 0)))


def test_bootstrap_median_ci_brackets_the_median():
    x = np.random.default_rng(1).normal(2.0, 1.0, 400)
    med, low, high = F.bootstrap_median_ci(np.r_[x, np.nan])
    assert low < med < high and low < 2.0 < high and high - low < 0.4
    assert F.bootstrap_median_ci([3.0]) == (3.0, 3.0, 3.0)
    assert all(np.isnan(F.bootstrap_median_ci([np.nan])))


def test_parameter_bins_grid_and_continuous():
    index, centres = F.parameter_bins(np.array([0.3, 0.6, 0.3, 0.45]))
    assert list(centres) == [0.3, 0.45, 0.6] and list(index) == [0, 2, 0, 1]
    values = np.random.default_rng(0).uniform(0, 1, 200)
    index, centres = F.parameter_bins(values)
    assert len(centres) == F.CONTINUOUS_BINS and np.all(np.diff(centres) > 0)
    assert np.bincount(index).min() >= 20


def test_break_wraps_and_varied_parameters():
    x, y = F.break_wraps(np.arange(4.0), np.array([6.0, 6.2, 0.1, 0.3]))
    assert np.isnan(y[2]) and np.isnan(x[2]) and len(y) == 5
    df = pd.DataFrame({"psi_max": [0.6, 0.6], "delta_phi": [0.5, 0.6], "terrain": ["flat"] * 2})
    assert varied_parameters(df) == ["delta_phi"]
    # a value set per terrain (terrain.params) is a property of the terrain, not a varied parameter
    per_terrain = pd.DataFrame(
        {"n_segments": [3] * 4, "terrain": ["flat", "flat", "rough", "rough"], "t_rise": [0.1, 0.1, 0.12, 0.12]}
    )
    assert varied_parameters(per_terrain) == []


def test_bootstrap_large_sample_uses_order_statistics():
    x = np.random.default_rng(2).normal(0.0, 1.0, 40_000)
    med, low, high = F.bootstrap_median_ci(x)
    # standard error of the median of N(0, 1): sqrt(pi / 2) / sqrt(n)
    se = np.sqrt(np.pi / 2) / np.sqrt(x.size)
    assert high - low == pytest.approx(2 * 1.96 * se, rel=0.15)
    assert low < med < high


def test_not_a_results_directory(tmp_path):
    from segwalk_mjx.sweep.config import UserError

    with pytest.raises(UserError, match="not a segwalk results directory"):
        write_report(tmp_path)
    with pytest.raises(UserError, match="not a directory"):
        write_report(tmp_path / "missing")

"""Sections 3d-3f of the report (report/maps.py) on synthetic trials tables with known answers; no simulation."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from segwalk_mjx.report import maps
from segwalk_mjx.report.cases import _param_defaults
from segwalk_mjx.report.report import write_report
from segwalk_mjx.report.stats import success_mask

RISERS = (0.01, 0.02, 0.03, 0.04, 0.05)  # m
# Easiest riser at which each robot length's success probability drops (None: never).
RISER_BREAKS = {3: 0.03, 5: 0.05, 8: None}
P_WALKS, P_BREAKS = 0.92, 0.05
TRIALS_PER_POINT = 40  # a 0.92 vs 0.05 rate is then far from 50% with overwhelming probability


def _trial(n, terrain, ok, rng, **params) -> dict:
    return {
        "n_segments": n,
        "terrain": terrain,
        "lock_time_periods": rng.uniform(1.0, 6.0) if ok else np.nan,
        "fell": False,
        "diverged": False,
        "speed_mps": 0.02 * n + rng.normal(0.0, 0.005),
        **params,
    }


def _finish(rows: list[dict]) -> pd.DataFrame:
    df = pd.DataFrame(rows)
    df["trial_id"] = np.arange(len(df))
    df["case_id"] = df.groupby([c for c in df if c not in TRIAL_COLUMNS], sort=False, dropna=False).ngroup()
    df["period_s"] = 1.0
    df["steady_error_mean_rad"] = 0.1
    return df


TRIAL_COLUMNS = {"lock_time_periods", "fell", "diverged", "speed_mps", "trial_id"}


@pytest.fixture(scope="module")
def stairs_trials() -> pd.DataFrame:
    """Stairs trials of 3, 5 and 8 segments over RISERS with the breaks of RISER_BREAKS, plus flat trials."""
    rng = np.random.default_rng(13)
    rows = []
    for n, brk in RISER_BREAKS.items():
        for riser in RISERS:
            p = P_BREAKS if brk is not None and riser >= brk - 1e-12 else P_WALKS
            rows += [_trial(n, "stairs", rng.random() < p, rng, stair_riser=riser) for _ in range(TRIALS_PER_POINT)]
        rows += [_trial(n, "flat", rng.random() < 0.8, rng, stair_riser=0.04) for _ in range(20)]
    return _finish(rows)


KP_VALUES = (5.0, 10.0, 20.0)  # servo_kp grid; 20 is the Table I default
FRICTION_VALUES = (0.5, 1.0, 1.5)  # foot_friction grid; 1.0 is the default


@pytest.fixture(scope="module")
def grid_trials() -> pd.DataFrame:
    """3 and 5 segments on flat and rough over a servo_kp x foot_friction grid, success rising with both,
    some diverged trials."""
    rng = np.random.default_rng(7)
    rows = []
    for n in (3, 5):
        for terrain in ("flat", "rough"):
            for kp in KP_VALUES:
                for friction in FRICTION_VALUES:
                    p = 0.2 + 0.3 * KP_VALUES.index(kp) / 2 + 0.3 * FRICTION_VALUES.index(friction) / 2
                    for _ in range(int(rng.integers(3, 12))):  # some cells below MIN_CELL_TRIALS
                        row = _trial(n, terrain, rng.random() < p, rng, servo_kp=kp, foot_friction=friction)
                        row["diverged"] = bool(rng.random() < 0.05)
                        rows.append(row)
    return _finish(rows)


def _figure_written(figdir, stem) -> bool:
    png = figdir / f"{stem}.png"
    return png.is_file() and png.stat().st_size > 5000 and (figdir / f"{stem}.pdf").is_file()


def test_break_points_find_the_known_riser_per_robot_length(stairs_trials):
    assert maps.difficulty_parameters(stairs_trials) == ["stair_riser"]
    curves = maps.difficulty_curves(stairs_trials, "stair_riser")
    assert {r["n"] for r in curves} == {TRIALS_PER_POINT}  # only stairs trials, one bin per riser
    for n, brk in RISER_BREAKS.items():
        point = maps.break_point([r for r in curves if r["n_segments"] == n], direction=1)
        assert point["hardest"] == pytest.approx(RISERS[-1])
        if brk is None:
            assert math.isnan(point["breaks_at"]) and math.isnan(point["last_walking"])
            assert maps.break_text(point) == "walks at the hardest value tested (0.05)"
        else:
            assert point["breaks_at"] == pytest.approx(brk)
            assert point["last_walking"] == pytest.approx(RISERS[RISERS.index(brk) - 1])


def test_break_point_of_a_parameter_that_is_harder_when_smaller():
    curve = [{"value": v, "rate": r} for v, r in ((0.05, 0.1), (0.1, 0.3), (0.2, 0.9), (0.4, 1.0))]
    point = maps.break_point(curve, direction=-1)  # rough_corr_length: the easiest value is the largest
    assert (point["breaks_at"], point["last_walking"], point["hardest"]) == (0.1, 0.2, 0.05)
    assert math.isnan(maps.break_point([{"value": 1.0, "rate": 0.2}], 1)["last_walking"])


def test_robot_length_numbers_equal_direct_computations(grid_trials):
    rows = maps.robot_length_rows(grid_trials)
    assert [(r["terrain"], r["n_segments"]) for r in rows] == [("flat", 3), ("flat", 5), ("rough", 3), ("rough", 5)]
    ok = success_mask(grid_trials)
    for r in rows:
        sel = ((grid_trials["terrain"] == r["terrain"]) & (grid_trials["n_segments"] == r["n_segments"])).to_numpy()
        sub = grid_trials[sel]
        alive = sub[~sub["diverged"]]
        assert r["legs"] == 2 * r["n_segments"]
        assert (r["n"], r["success"]) == (len(sub), int(ok[sel].sum()))
        assert r["rate"] == pytest.approx(ok[sel].mean())
        assert r["low"] <= r["rate"] <= r["high"]
        assert r["locked"] == int(alive["lock_time_periods"].notna().sum())
        assert r["lock"] == pytest.approx(alive["lock_time_periods"].median())  # pandas skips NaN
        assert r["speed"] == pytest.approx(alive["speed_mps"].median())
        assert r["lock_low"] <= r["lock"] <= r["lock_high"]


def test_map_cells_equal_a_direct_groupby(grid_trials):
    assert maps.map_pairs(grid_trials) == [("foot_friction", "servo_kp")]  # PARAM_NAMES order
    sub = grid_trials[(grid_trials["terrain"] == "rough") & (grid_trials["n_segments"] == 5)].copy()
    grid = maps.parameter_map(sub, "foot_friction", "servo_kp")
    assert list(grid["x"]) == list(FRICTION_VALUES) and list(grid["y"]) == list(KP_VALUES)
    sub["ok"] = success_mask(sub)
    sub["alive_lock"] = sub["lock_time_periods"].where(~sub["diverged"])
    direct = sub.groupby(["servo_kp", "foot_friction"]).agg(
        n=("ok", "size"), rate=("ok", "mean"), lock=("alive_lock", "median")
    )
    for (kp, friction), cell in direct.iterrows():
        j, i = KP_VALUES.index(kp), FRICTION_VALUES.index(friction)
        assert grid["count"][j, i] == cell["n"]
        assert grid["success"][j, i] == pytest.approx(cell["rate"])
        assert grid["lock"][j, i] == pytest.approx(cell["lock"], nan_ok=True)
    assert grid["count"].sum() == len(sub)


def test_star_sits_at_the_table_one_defaults(grid_trials, tmp_path):
    defaults = _param_defaults()
    centres = np.array(FRICTION_VALUES)
    assert maps.star_position(centres, defaults["foot_friction"], grid_trials["foot_friction"]) == 1.0
    assert maps.star_position(np.array(KP_VALUES), defaults["servo_kp"], grid_trials["servo_kp"]) == 2.0
    assert maps.star_position(centres, 3.0, grid_trials["foot_friction"]) is None  # outside the tested range
    fig = maps.maps_figure(grid_trials, [("foot_friction", "servo_kp")], [("flat", 3), ("rough", 5)])
    stars = [
        (float(line.get_xdata()[0]), float(line.get_ydata()[0]))
        for ax in fig.axes
        for line in ax.get_lines()
        if line.get_marker() == "*"
    ]
    assert stars == [(1.0, 2.0)] * 4  # 2 rows (success, lock time) x 2 groups
    shifted = grid_trials.assign(servo_kp=grid_trials["servo_kp"] / 4)  # default 20 now above the range
    fig = maps.maps_figure(shifted, [("foot_friction", "servo_kp")], [("flat", 3)])
    assert not [line for ax in fig.axes for line in ax.get_lines() if line.get_marker() == "*"]


def test_nothing_varies_says_so_and_writes_no_figure(tmp_path):
    rng = np.random.default_rng(0)
    df = _finish([_trial(3, "stairs", rng.random() < 0.5, rng, stair_riser=0.04, servo_kp=kp) for kp in (5, 10) * 5])
    figdir = tmp_path / "figures"
    assert "Only one robot length (3 segments) in this sweep" in maps.robot_length_section(df, figdir)
    assert "No terrain-shape parameter varies on its terrain" in maps.difficulty_section(df, figdir)
    assert "Fewer than two controller or physical parameters vary" in maps.maps_section(df, figdir)
    assert not figdir.exists() or not any(figdir.iterdir())
    empty = df.iloc[:0]
    assert "No trials: no robot-length figure." in maps.robot_length_section(empty, figdir)
    assert "No terrain-shape" in maps.difficulty_section(empty, figdir) and "Fewer" in maps.maps_section(empty, figdir)
    assert not figdir.exists() or not any(figdir.iterdir())
    # A riser swept on flat ground only is not a difficulty axis: it shapes the stairs.
    flat = df.assign(terrain="flat", stair_riser=np.tile(RISERS, 2))
    assert maps.difficulty_parameters(flat) == []


def test_sections_write_figures_and_tables_when_things_vary(stairs_trials, grid_trials, tmp_path):
    figdir = tmp_path / "figures"
    length_md = maps.robot_length_section(grid_trials, figdir)
    assert _figure_written(figdir, "fig3d_robot_length")
    assert "![fig3d_robot_length](figures/fig3d_robot_length.png)" in length_md
    assert "marginal over the varied parameters (foot_friction, servo_kp)" in length_md
    assert "| rough | 5 | 10 |" in length_md
    difficulty_md = maps.difficulty_section(stairs_trials, figdir)
    assert _figure_written(figdir, "fig3e_difficulty")
    assert "| stair_riser | stairs | 3 | 6 | 0.04 | 5 | below 50% from 0.03 (last value at or above 50%: 0.02) |" in (
        difficulty_md
    )
    assert "| stair_riser | stairs | 8 | 16 | 0.04 | 5 | walks at the hardest value tested (0.05) |" in difficulty_md
    maps_md = maps.maps_section(grid_trials, figdir)
    assert _figure_written(figdir, "fig3f_maps")
    assert "foot_friction x servo_kp" in maps_md and "(4 of 4 groups" in maps_md


def test_write_report_on_a_results_directory_without_time_series(stairs_trials, grid_trials, tmp_path):
    """A trials table and a manifest are enough: Figs. 1-2 say there is no series, 3d-3f are drawn."""
    results = tmp_path / "results"
    results.mkdir()
    df = pd.concat([stairs_trials, grid_trials.assign(stair_riser=0.04)], ignore_index=True)
    df["trial_id"] = np.arange(len(df))
    df["case_id"] = df.groupby(
        ["n_segments", "terrain", "stair_riser", "servo_kp", "foot_friction"], dropna=False
    ).ngroup()
    df.to_parquet(results / "trials.parquet", index=False)
    (results / "manifest.json").write_text(json.dumps({"name": "synthetic", "status": "complete"}))
    report = write_report(results).read_text()
    for section in ("### 3d. Robot length", "### 3e. Terrain difficulty", "### 3f. Parameter maps"):
        assert section in report
    assert "| foot_friction x servo_kp | stairs |" not in report  # the stairs trials test no servo_kp
    for stem in ("fig3d_robot_length", "fig3e_difficulty", "fig3f_maps"):
        assert f"(figures/{stem}.png)" in report and _figure_written(results / "figures", stem)

"""segwalk compare: intervals with known answers, two real tables of identical code that agree,
and changed tables that do not."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from segwalk_mjx import cli
from segwalk_mjx.report.compare import compare_tables, format_comparison, median_difference, proportion_difference

DATA = Path(__file__).with_name("data")


def _quick(name: str) -> pd.DataFrame:
    return pd.read_csv(DATA / name).assign(n_segments=3)


def test_proportion_difference_matches_newcombe_1998():
    # Newcombe (1998), Statistics in Medicine 17:873, Table II example (b): 56/70 against 48/80,
    # method 10 (hybrid score): difference 0.2000, 95% interval 0.0524 to 0.3339.
    d, lo, hi = proportion_difference(48, 80, 56, 70)
    assert d == pytest.approx(0.2) and lo == pytest.approx(0.0524, abs=1e-4) and hi == pytest.approx(0.3339, abs=1e-4)
    d, lo, hi = proportion_difference(1000, 1000, 1000, 1000)  # both 100%: nothing to separate
    assert d == 0 and lo < 0 < hi


def test_median_difference_is_centred_and_covers_a_known_shift():
    rng = np.random.default_rng(1)
    a, b = rng.normal(1.0, 0.1, 500), rng.normal(1.05, 0.1, 500)
    d, lo, hi = median_difference(a, b)
    assert d == pytest.approx(np.median(b) - np.median(a)) and lo < 0.05 < hi and lo > 0
    assert np.isnan(median_difference([], b)[0])


def test_two_hosts_of_identical_code_agree_and_a_changed_gait_does_not():
    a, b = _quick("compare_host_a.csv"), _quick("compare_host_b.csv")
    rows, notes = compare_tables(a, b)
    assert notes == [] and len(rows) == 2 * 4  # two cases (flat, rough) x four statistics
    assert rows["agree"].all(), rows
    slower = b.assign(speed_mps=b["speed_mps"] * 0.8)
    rows, _ = compare_tables(a, slower)
    verdict = rows.set_index(["terrain", "statistic"])["agree"]
    assert not verdict[("flat", "speed_mps")] and not verdict[("rough", "speed_mps")]
    assert verdict[("flat", "lock_time_periods")] and verdict[("rough", "success")]
    text = format_comparison(rows, [], "A", "B")
    assert "2 of 8 comparisons disagree at 95%" in text and "| **no** |" in text


def test_cases_are_matched_by_varied_parameters_and_unmatched_ones_named():
    a = _quick("compare_host_a.csv").assign(t_rise=0.1)
    b = pd.concat([a.assign(t_rise=0.1), a.assign(t_rise=0.3)], ignore_index=True)
    rows, notes = compare_tables(a, b)
    assert set(rows["t_rise"]) == {0.1} and rows["agree"].all()
    assert notes == ["n_segments 3, terrain flat, t_rise 0.3: only in B (8 trials)",
                     "n_segments 3, terrain rough, t_rise 0.3: only in B (8 trials)"]  # fmt: skip


def _results_dir(path: Path, table: pd.DataFrame, status="complete") -> Path:
    path.mkdir()
    (path / "manifest.json").write_text(json.dumps({"status": status}))
    table.to_parquet(path / "trials.parquet")
    return path


def test_cli_prints_and_writes_the_comparison(tmp_path, capsys):
    a = _results_dir(tmp_path / "a", _quick("compare_host_a.csv"))
    b = _results_dir(tmp_path / "b", _quick("compare_host_b.csv"))
    assert cli.main(["compare", str(a), str(b), "--out", str(tmp_path / "cmp.md")]) == 0
    out = capsys.readouterr().out
    assert "0 of 8 comparisons disagree" in out and (tmp_path / "cmp.md").read_text() == out
    unfinished = _results_dir(tmp_path / "c", _quick("compare_host_a.csv"), status="running")
    assert cli.main(["compare", str(a), str(unfinished)]) == 2
    assert f"compare: the sweep in {unfinished} is not finished" in capsys.readouterr().err
    assert cli.main(["compare", str(a), str(tmp_path / "nothing")]) == 2
    assert "compare:" in capsys.readouterr().err


def test_phaser_verdicts_say_when_a_and_b_fitted_the_phaser_on_other_trials():
    a, b = _quick("compare_host_a.csv"), _quick("compare_host_b.csv")
    shifted_error = b.assign(steady_error_mean_rad=b["steady_error_mean_rad"] * 3.0)
    rows, _ = compare_tables(a, shifted_error)  # same trial ids: same calibration blocks
    verdict = rows.set_index(["terrain", "statistic"])["agree"]
    assert rows["same_phaser_trials"].all() and not verdict[("flat", "steady_error_mean_rad")]
    other_trials = shifted_error.assign(trial_id=shifted_error["trial_id"] + 1000)
    rows, _ = compare_tables(a, other_trials)
    verdict = rows.set_index(["terrain", "statistic"])["agree"]
    assert not rows["same_phaser_trials"].any() and not verdict[("flat", "steady_error_mean_rad")]
    text = format_comparison(rows, [], "A", "B")
    assert "(*) 2 steady error verdicts compare Phasers fitted on different trials" in text
    assert text.count(" (*) |") == 2 and "| **no** (*) |" in text
    assert "(*)" not in format_comparison(compare_tables(a, shifted_error)[0], [], "A", "B")
    # Only the first calibration_trials ids name the block: B's later trials may differ.
    later = b.assign(trial_id=np.where(b.groupby("terrain").cumcount() >= 4, b["trial_id"] + 1000, b["trial_id"]))
    rows, _ = compare_tables(a, later, calibration_trials=(4, 4))
    assert rows["same_phaser_trials"].all()
    rows, _ = compare_tables(a, later, calibration_trials=(8, 8))
    assert not rows["same_phaser_trials"].any()
    # A sweep of B's trials under other ids (random_offset) fitted its Phaser on the same trials.
    rows, _ = compare_tables(a, other_trials, random_offsets=(0, -1000))
    assert rows["same_phaser_trials"].all()


def test_the_hilbert_steady_error_is_compared_where_both_tables_have_it():
    a, b = _quick("compare_host_a.csv"), _quick("compare_host_b.csv")
    a, b = (t.assign(steady_error_hilbert_rad=t["steady_error_mean_rad"] * 1.1) for t in (a, b))
    rows, _ = compare_tables(a, b.assign(steady_error_hilbert_rad=b["steady_error_hilbert_rad"] * 3.0))
    verdict = rows.set_index(["terrain", "statistic"])["agree"]
    assert len(rows) == 2 * 5 and not verdict[("flat", "steady_error_hilbert_rad")]
    assert verdict[("flat", "steady_error_mean_rad")]
    rows, _ = compare_tables(a, b.drop(columns="steady_error_hilbert_rad"))
    assert "steady_error_hilbert_rad" not in set(rows["statistic"])

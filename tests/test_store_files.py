"""ResultsDir owns the file names of a results directory and the Phaser file format: what the
sweep writes through it, the report reads back through it, and every way a Phaser file can be
bad is named."""

import numpy as np

from segwalk_mjx.metrics.phaser import Phaser
from segwalk_mjx.report.results import load_results
from segwalk_mjx.sweep.store import ResultsDir, atomic_write_npz, id_of


def circle_trials(n_trials=2, samples=1200, rate_hz=100.0, period_s=0.8, seed=0):
    """(3, T) noisy signals of one limit cycle per trial, about 15 cycles each."""
    rng = np.random.default_rng(seed)
    t = np.arange(samples) / rate_hz
    out = []
    for _ in range(n_trials):
        phase = 2 * np.pi * t / period_s + rng.uniform(0, 2 * np.pi)
        signal = np.stack([np.cos(phase), np.sin(phase), 0.3 * np.cos(phase + 1.0)])
        out.append(signal + rng.normal(0, 0.05, signal.shape))
    return out


def test_a_saved_phaser_reads_back_and_gives_the_same_phases(tmp_path):
    store = ResultsDir(tmp_path)
    store.create()
    trials = circle_trials()
    phaser = Phaser.fit(trials)
    record = store.save_phaser(3, phaser)
    assert store.phaser_path(3).name == "case_000003.npz"
    assert record["bytes"] == store.phaser_path(3).stat().st_size
    saved = store.read_phaser(3)
    assert saved.status == "ok" and saved.reason == "saved Phaser"
    again = saved.phaser.phase_batch(np.stack(trials), backend="numpy")
    np.testing.assert_array_equal(again, phaser.phase_batch(np.stack(trials), backend="numpy"))
    assert store.phaser_case_ids() == [3]
    assert store.check_phaser(3) is None


def test_each_kind_of_bad_phaser_file_is_named(tmp_path):
    store = ResultsDir(tmp_path)
    store.create()
    assert store.read_phaser(0).status == "missing"
    store.save_phaser_failure(1, "ValueError: no usable trial")
    failed = store.read_phaser(1)
    assert failed.phaser is None and failed.status == "failed" and "no usable trial" in failed.reason
    store.phaser_path(2).write_bytes(b"not a zip file")
    assert store.read_phaser(2).status == "unreadable"
    atomic_write_npz(store.phaser_path(4), {"mean": np.zeros(3)})  # a valid npz, not a Phaser
    assert store.read_phaser(4).status == "invalid"
    assert store.check_phaser(4).startswith("not a Phaser")
    assert store.phaser_case_ids() == [1, 2, 4]


def test_time_series_and_chunk_tables_are_listed_by_id(tmp_path):
    store = ResultsDir(tmp_path)
    store.create()
    for trial_id in (12, 5):
        atomic_write_npz(store.timeseries_path(trial_id), {"time": np.arange(4.0) * trial_id})
    (store.timeseries_dir / "trial_notes.npz").write_bytes(b"")  # a stray name, not a trial
    assert store.timeseries_ids() == [5, 12]
    np.testing.assert_array_equal(store.read_timeseries(12)["time"], [0.0, 12.0, 24.0, 36.0])
    assert id_of(store.chunk_path(7)) == 7 and store.chunk_path(7).name == "chunk_00007.parquet"
    assert store.chunk_table_paths() == []


def test_the_report_reads_phasers_and_time_series_through_the_store(tmp_path):
    store = ResultsDir(tmp_path)
    store.create()
    store.save_phaser(0, Phaser.fit(circle_trials()))
    store.save_phaser_failure(1, "RuntimeError: degenerate signals")
    atomic_write_npz(store.timeseries_path(9), {"time": np.arange(3.0)})
    store.timeseries_path(10).write_bytes(b"torn")
    results = load_results(tmp_path)
    assert results.partial and results.timeseries_ids() == [9, 10]
    phaser, reason = results.saved_phaser(0)
    assert isinstance(phaser, Phaser) and reason == "saved Phaser"
    assert results.saved_phaser(1) == (None, "Phaser fit failed in the sweep (RuntimeError: degenerate signals)")
    assert results.load_timeseries(9)["time"].tolist() == [0.0, 1.0, 2.0]
    assert results.load_timeseries(10) is None
    assert any("trial_000010.npz unreadable" in note for note in results.notes)

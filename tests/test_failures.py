"""Failures fail: a metric that raises stops the run (exit 1, the chunk and case named, the chunk
left pending for resume); warnings are silenced only where they are expected; a JAX internal
that moved is said out loud."""

import json
import warnings

import numpy as np
import pandas as pd
import pytest

from segwalk_mjx import cli
from segwalk_mjx.sweep import engine, runner, runtime
from segwalk_mjx.sweep.config import load_sweep
from segwalk_mjx.sweep.store import ResultsDir

TINY = """
[sweep]
name = "failures"
seed = 3
trials = 2
chunk_size = 2
duration_s = 1.0
[robot]
segments = 2
[terrain]
kinds = ["flat", "rough"]
[metrics]
transient_s = 0.2
"""


@pytest.mark.slow  # two short sweeps in process
@pytest.mark.parametrize("overlap", ["0", "1"], ids=["inline", "worker-thread"])
def test_a_failing_metric_stops_the_run_and_resume_retries_its_chunk(capsys, monkeypatch, tmp_path, overlap):
    """Inline (CPU) and in the worker thread that finishes chunks while the next one simulates."""
    from segwalk_mjx.metrics import gait

    monkeypatch.setenv("SEGWALK_OVERLAP", overlap)

    sweep_file = tmp_path / "tiny.toml"
    sweep_file.write_text(TINY)
    out = tmp_path / "out"
    real = gait.summarize_batch
    calls = []

    def second_call_fails(*args, **kwargs):  # chunk 1 holds case 1 (rough), the second call
        calls.append(1)
        if len(calls) == 2:
            raise FloatingPointError("injected failure")
        return real(*args, **kwargs)

    monkeypatch.setattr(gait, "summarize_batch", second_call_fails)
    code = cli.main(["run", str(sweep_file), "--out", str(out), "--no-progress", "--device", "cpu"])
    err = capsys.readouterr().err
    assert code == 1, err
    line = [m for m in err.splitlines() if "injected failure" in m]
    assert len(line) == 1 and line[0].startswith("segwalk: error: metrics of chunk 1 failed for case 1"), err
    assert "rough" in line[0] and "trials 2..3" in line[0] and f"`segwalk resume {out}`" in line[0]
    assert "internal error" not in err and "Traceback" not in err
    store = ResultsDir(out)
    assert set(store.done_chunks()) == {0}  # chunk 1 is not marked done
    assert not (out / "chunks" / "chunk_00001.parquet").exists() and not store.trials_path.exists()
    manifest = json.loads(store.manifest_path.read_text())
    assert manifest["status"] == "running" and manifest["sessions"][-1]["status"] == "failed"

    monkeypatch.setattr(gait, "summarize_batch", real)
    code = cli.main(["resume", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "1 of 2 chunks done" in err
    table = pd.read_parquet(store.trials_path)
    assert list(table["trial_id"]) == [0, 1, 2, 3] and table["metrics_ok"].all()
    assert np.isfinite(table["speed_mps"]).all()
    assert [e["chunk"] for e in store.read_ledger()] == [0, 1]


def _bare_run(tmp_path, log):
    """A ``_Run`` of a planned (not simulated) sweep, enough for ``fit_phaser``."""
    sweep_file = tmp_path / "tiny.toml"
    sweep_file.write_text(TINY)
    store = ResultsDir(tmp_path / "out")
    store.create()
    manifest = engine.start_results_dir(load_sweep(sweep_file), store, sweep_text=TINY)
    return runner._Run(load_sweep(sweep_file), store, manifest, nan_trial_ids=(), progress=False, log=log)


def test_phaser_fit_silences_only_runtime_warnings(monkeypatch, tmp_path):
    from segwalk_mjx.metrics import gait

    def noisy_fit(trial_obs, order):
        np.nanmean(np.full(3, np.nan))  # NumPy's RuntimeWarning on NaN frames: expected, silenced
        warnings.warn("a deprecation a maintainer must see", DeprecationWarning, stacklevel=1)
        raise ValueError("too little data")

    monkeypatch.setattr(gait, "fit_phaser_from_obs", noisy_fit)
    logged = []
    run = _bare_run(tmp_path, logged.append)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run.fit_phaser(0, [])
    assert [w.category for w in caught] == [DeprecationWarning]
    assert run.phasers[0] is None and 0 in run.failed_cases  # the failed fit is recorded as such
    assert len(logged) == 1 and "Phaser fit failed for case 0" in logged[0] and "too little data" in logged[0]


def test_backend_probe_says_when_the_jax_internal_moved(monkeypatch):
    from jax._src import xla_bridge

    monkeypatch.delattr(xla_bridge, "backends_are_initialized")
    logged = []
    assert runtime._backends_initialized(logged.append) is False
    assert len(logged) == 1 and "cannot tell whether JAX has already started" in logged[0]


def test_backend_probe_answers_while_the_internal_exists():
    import jax

    jax.devices()  # started by now in any case
    assert runtime._backends_initialized(pytest.fail) is True

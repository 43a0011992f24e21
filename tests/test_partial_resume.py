"""``segwalk resume DIR --segments N``: one robot's chunks first, the rest later, the same table.

When device time is short the most wanted half of a sweep runs first; the run stays partial (not
complete, no ``trials.parquet``) until a plain resume runs the other robots' chunks."""

import json

import pandas as pd
import pytest

from segwalk_mjx.cli import main
from segwalk_mjx.sweep.checks import status
from segwalk_mjx.sweep.config import sweep_from_dict
from segwalk_mjx.sweep.engine import resume_sweep, run_sweep
from segwalk_mjx.sweep.runtime import Runtime
from segwalk_mjx.sweep.store import ResultsDir

SWEEP = {
    "sweep": {"name": "partial", "seed": 5, "trials": 2, "chunk_size": 2, "duration_s": 0.5},
    "robot": {"segments": [2, 3]},
    "terrain": {"kinds": ["floating"]},
    "metrics": {"calibration_trials": 2, "transient_s": 0.1},
    "output": {"timeseries_trials": 0},
}
CPU = Runtime(device="cpu", use_cache=False)


def test_resume_with_segments_runs_that_robot_only_then_the_rest(tmp_path, monkeypatch):
    from segwalk_mjx.sweep import runner

    out = tmp_path / "run"
    sweep = sweep_from_dict(SWEEP)
    real_run_group = runner._Run.run_group

    def stop_before_chunks(self, group, pending):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner._Run, "run_group", stop_before_chunks)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(sweep, out, runtime=CPU, progress=False, log=lambda m: None)
    monkeypatch.setattr(runner._Run, "run_group", real_run_group)

    lines = []
    with pytest.raises(Exception, match=r"--segments 5: this sweep's robots have 2, 3 segments"):
        resume_sweep(out, runtime=CPU, progress=False, log=lines.append, segments=[5])

    res = resume_sweep(out, runtime=CPU, progress=False, log=lines.append, segments=[3])
    assert res["status"] == "partial" and res["chunks_left"] == 1
    store = ResultsDir(out)
    done = store.done_chunks()
    assert {c.n_segments for c in sweep.chunks() if c.chunk_id in done} == {3}
    assert not store.trials_path.exists()
    manifest = json.loads(store.manifest_path.read_text())
    assert manifest["status"] == "partial" and manifest["sessions"][-1]["status"] == "partial"
    assert status(out)["state"] == "partial"
    assert any("1 chunks left" in line for line in lines)

    assert main(["resume", str(out), "--device", "cpu", "--no-progress"]) == 0
    df = pd.read_parquet(store.trials_path)
    assert sorted(df["n_segments"].unique()) == [2, 3] and len(df) == 4
    assert json.loads(store.manifest_path.read_text())["status"] == "complete"

"""``chunk_size = "auto"``: the plan (memory, platform maximum, group size, padding) and a run
that records the size it planned, so that run, resume and validate agree on the chunks."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from segwalk_mjx.errors import SweepError
from segwalk_mjx.sweep import chunk_plan
from segwalk_mjx.sweep.chunk_plan import with_chunk_size
from segwalk_mjx.sweep.config import load_sweep, sweep_from_dict
from segwalk_mjx.sweep.cost import padding_at
from segwalk_mjx.sweep.engine import _load_same

ROOT = Path(__file__).resolve().parents[1]


def _sweep(**sweep):
    return sweep_from_dict(
        {
            "sweep": {"trials": 100, **sweep},
            "robot": {"segments": [3, 8]},
            "terrain": {"kinds": ["flat", "rough", "hill"], "duration_s": {"hill": 45.0}},
        }
    )


def test_auto_is_the_default_and_a_number_still_fixes_the_size():
    assert _sweep().chunk_size_auto
    fixed = _sweep(chunk_size=64)
    assert not fixed.chunk_size_auto and fixed.chunk_size == 64 and fixed.chunk_plan is None
    with pytest.raises(SweepError, match=r'sweep.chunk_size="big" .* expected an integer >= 1 or "auto"'):
        _sweep(chunk_size="big")
    with pytest.raises(SweepError, match=r"sweep.chunk_size=0 must be an integer >= 1"):
        _sweep(chunk_size=0)


def test_paper_sweep_gets_whole_groups_without_padding():
    # Groups of 3,000 (20 s) and 1,000 (45 s, 70 s) trials per robot: 1,000 pads nothing.
    plan = chunk_plan.nominal_plan(load_sweep(ROOT / "sweeps" / "paper.toml", chunk_size="auto"))
    assert (plan.chunk_size, plan.padding, plan.limited_by, plan.bound) == (1000, 0.0, "trials", 3000)


def test_memory_bounds_the_chunk_and_padding_is_then_minimised():
    sweep = _sweep()  # groups of 200 trials (20 s) and 100 (45 s) per robot
    device, host = chunk_plan.bytes_per_trial(8, sweep.sim_config(8, 45.0).n_samples)
    assert host > 0 and device > chunk_plan.STATE_BYTES_BASE
    # Room for 150 trials of the largest kind, in each of the chunks a GPU holds at once.
    free = 150 * chunk_plan.CHUNKS_ON_DEVICE * device / chunk_plan.MEMORY_FRACTION
    plan = chunk_plan.plan_chunk_size(sweep, "gpu", free, measured=True)
    assert plan.limited_by == "memory" and plan.bound == 150
    # 100 trials: the 200-trial groups take two chunks, the 100-trial ones one; nothing padded.
    assert plan.chunk_size == 100 and plan.padding == 0.0
    assert all(padding_at(sweep, s) > 0 for s in range(101, 151))
    assert "150" in plan.describe() and "memory" in plan.describe()


def test_platform_maximum_and_cpu_memory():
    big = sweep_from_dict({"sweep": {"trials": 20_000}, "robot": {"segments": 3}})
    gpu = chunk_plan.plan_chunk_size(big, "gpu", 80e9)
    assert gpu.limited_by == "max_chunk" and gpu.bound == chunk_plan.MAX_CHUNK["gpu"]
    assert gpu.chunk_size <= gpu.bound and gpu.padding <= padding_at(big, gpu.bound)
    cpu = chunk_plan.plan_chunk_size(big, "cpu", 64e9)
    assert cpu.bound == chunk_plan.MAX_CHUNK["cpu"]
    # On CPU the device is the host: its record copies count against the same memory.
    tiny = chunk_plan.plan_chunk_size(big, "cpu", 10 * cpu.bytes_per_trial / chunk_plan.MEMORY_FRACTION)
    assert tiny.limited_by == "memory" and tiny.bound == 10
    device, host = chunk_plan.bytes_per_trial(3, big.sim_config(3).n_samples)
    assert cpu.bytes_per_trial == device + host


def test_unknown_memory_leaves_the_other_bounds():
    plan = chunk_plan.plan_chunk_size(_sweep(), "gpu", None)
    assert plan.free_bytes is None and plan.limited_by == "trials" and plan.bound == 200
    assert plan.chunk_size == 100 and plan.padding == 0.0  # 200 would pad the 45 s groups by half


def test_resume_of_an_auto_file_uses_the_runs_size(tmp_path):
    """A file that leaves the size to the plan, against the run it started: the stored size wins,
    also for runs made before "auto" was the default (no chunk_size override on record)."""
    path = tmp_path / "s.toml"
    path.write_text('[sweep]\ntrials = 30\n[robot]\nsegments = 3\n[terrain]\nkinds = ["flat", "rough"]\n')
    auto = load_sweep(path)
    old_run = with_chunk_size(auto, 256)  # what the file resolved to before "auto"
    manifest = {"sweep": old_run.resolved, "sweep_hash": old_run.hash, "overrides": {}}
    assert auto.hash != old_run.hash
    assert _load_same(path, manifest).hash == old_run.hash
    planned = with_chunk_size(auto, 12)
    manifest = {"sweep": planned.resolved, "sweep_hash": planned.hash, "overrides": {"chunk_size": 12}}
    assert _load_same(path, manifest).hash == planned.hash


@pytest.mark.slow
def test_run_records_the_planned_size_and_run_resume_validate_agree(tmp_path):
    sweep_file = tmp_path / "auto.toml"
    sweep_file.write_text(
        '[sweep]\nname = "auto"\ntrials = 5\nduration_s = 1.0\n[robot]\nsegments = 3\n[sim]\nobs_every = 20\n'
        '[terrain]\nkinds = ["flat"]\n[metrics]\ncalibration_trials = 3\ntransient_s = 0.5\n'
        "[output]\ntimeseries_trials = 0\n"
    )
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("XLA_FLAGS", None)
    out = tmp_path / "run"

    def segwalk(*args):
        cmd = [sys.executable, "-m", "segwalk_mjx.cli", *map(str, args)]
        return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)

    res = segwalk("run", sweep_file, "--out", out, "--device", "cpu", "--no-progress")
    assert res.returncode == 0, res.stderr
    assert "chunk_size auto: 5 trials per chunk on cpu" in res.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["overrides"]["chunk_size"] == 5 and manifest["sweep"]["sweep"]["chunk_size"] == 5
    assert manifest["chunk_plan"]["platform"] == "cpu" and manifest["chunk_plan"]["measured"] is True
    assert manifest["counts"]["chunks"] == 1
    again = segwalk("run", sweep_file, "--out", out, "--device", "cpu")
    assert again.returncode == 0 and "already holds the complete results" in again.stderr, again.stderr
    resumed = segwalk("resume", out)
    assert resumed.returncode == 0 and "nothing to resume" in resumed.stderr, resumed.stderr
    shown = segwalk("validate", sweep_file)
    assert shown.returncode == 0 and "chunk_size auto: planned for a 80 GB GPU" in shown.stdout, shown.stdout


def test_a_gpu_without_overlap_holds_one_chunk(monkeypatch):
    """With SEGWALK_OVERLAP=0 the runner keeps one chunk on the GPU, so the memory bound doubles."""
    big = sweep_from_dict({"sweep": {"trials": 20_000}, "robot": {"segments": 3}})
    one_chunk = 1_000 * chunk_plan.bytes_per_trial(3, big.sim_config(3).n_samples)[0] / chunk_plan.MEMORY_FRACTION
    monkeypatch.delenv("SEGWALK_OVERLAP", raising=False)
    assert chunk_plan.overlap_enabled("gpu") and not chunk_plan.overlap_enabled("cpu")
    overlapped = chunk_plan.plan_chunk_size(big, "gpu", one_chunk)
    assert overlapped.limited_by == "memory" and overlapped.bound == 500
    monkeypatch.setenv("SEGWALK_OVERLAP", "0")
    alone = chunk_plan.plan_chunk_size(big, "gpu", one_chunk)
    assert alone.limited_by == "memory" and alone.bound == 1000
    assert alone.bytes_per_trial == overlapped.bytes_per_trial / 2
    # validate's nominal plan is the default runner's: overlap on.
    assert chunk_plan.nominal_plan(big).bytes_per_trial == 2 * alone.bytes_per_trial

"""`segwalk bench` on CPU at its smallest: every row of the table, rates that follow from the
recorded step counts and times, ratios that follow from the rows, and the card and commit the
numbers belong to."""

import dataclasses
import json
import re
import subprocess
from pathlib import Path

import pytest

from segwalk_mjx.bench.__main__ import main
from segwalk_mjx.bench.bench import BenchSettings, robot_config, run_bench

pytestmark = pytest.mark.slow
ROWS = {"a_engine", "a_engine_feet_only", "b_bare_mjx_step", "c_cpu_mujoco_rollout", "d_cpu_reference_fsm"}


def test_bench_record_is_complete_and_consistent(tmp_path, capsys):
    import jax

    out = tmp_path / "bench.json"
    partial_saves = []

    def log(_line):  # called after each row, once the record before it is on disk
        if out.exists():
            partial_saves.append(json.loads(out.read_text()))

    settings = BenchSettings(
        segments=(2,), terrains=("flat",), batches=(4,), seconds=0.12, repeats=1,
        skip_cpu=True, skip_bare=True, skip_feet_only=True, contact_cap=1,
    )  # fmt: skip
    capped = run_bench(settings, str(out), log=log)["rows"]
    assert [r["row"] for r in capped] == ["a_engine"]  # the skips hold
    # One contact point for a robot standing on several feet: every trial may have lost one.
    assert capped[0]["contact_cap_hit"] == 4
    # A run cut off part way (a device's time limit) still names the card and the commit.
    assert partial_saves and all(p["partial"] and p["device"] and p["git_commit"] for p in partial_saves)
    assert all("env_steps_per_s" in r for p in partial_saves for r in p["rows"])
    # 2 segments and 0.12 s (3 samples of 20 steps): the smallest compile; one CPU reference trial per core.
    assert main(["--quick", "--segments", "2", "--seconds", "0.12", "--cpu-seconds", "0.12", "--out", str(out)]) == 0
    record = json.loads(out.read_text())
    rows = {r["row"]: r for r in record["rows"]}
    assert set(rows) == ROWS and len(record["rows"]) == len(ROWS)
    for name in ("a_engine", "a_engine_feet_only", "b_bare_mjx_step", "c_cpu_mujoco_rollout"):
        r = rows[name]
        assert r["n_segments"] == 2 and r["terrain"] == "flat" and r["diverged"] == 0
        assert r["n_steps"] == 60 and r["wall_s"] > 0  # 0.12 s at dt = 2 ms
        assert r["steps_per_s"] == pytest.approx(r["batch"] * r["n_steps"] / r["wall_s"], rel=1e-12), name
    assert rows["a_engine"]["batch"] == rows["b_bare_mjx_step"]["batch"] == 4 and rows["a_engine"]["compile_s"] >= 0
    ref = rows["d_cpu_reference_fsm"]
    assert ref["diverged"] == 0 and ref["steps"] == ref["batch"] * 60
    assert ref["steps_per_s"] == pytest.approx(ref["processes"] * ref["steps"] / ref["stepping_s"], rel=1e-12)

    (ratio,) = record["ratios"]
    engine = rows["a_engine"]["steps_per_s"]
    assert ratio["best_batch"] == 4 and ratio["engine_steps_per_s"] == engine
    assert ratio["vs_bare_mjx"] == pytest.approx(engine / rows["b_bare_mjx_step"]["steps_per_s"])
    assert ratio["vs_cpu_rollout"] == pytest.approx(engine / rows["c_cpu_mujoco_rollout"]["steps_per_s"])
    assert ratio["vs_cpu_reference"] == pytest.approx(engine / ref["steps_per_s"])

    dev = jax.devices()[0]
    assert record["device"] == dev.device_kind and record["platform"] == "cpu"
    assert record["versions"]["jax"] == jax.__version__ and record["versions"]["mujoco"]
    repo = Path(__file__).resolve().parents[1]
    head = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:  # a git checkout: the record names its commit
        assert record["git"]["commit"] == head.stdout.strip() and re.fullmatch(r"[0-9a-f]{40}", head.stdout.strip())
    printed = capsys.readouterr().out
    assert "| N | terrain | row |" in printed and "/ bare mjx.step" in printed
    assert sum(line.startswith("| 2 | flat |") for line in printed.splitlines()) == len(ROWS) + 1  # rows + ratio


TINY_SWEEP = """
[sweep]
name = "e2e"
trials = 3
chunk_size = 4
duration_s = 1.0
[robot]
segments = [2]
[terrain]
kinds = ["flat", "rough"]
[metrics]
transient_s = 0.2
calibration_trials = 3
"""


def test_end_to_end_row_times_a_real_sweep(tmp_path):
    """Row (e): the whole `segwalk run` path; its rate counts real trials' steps over the wall."""
    from segwalk_mjx.bench.end_to_end import bench_end_to_end, kernel_share

    path = tmp_path / "e2e.toml"
    path.write_text(TINY_SWEEP)
    kept = tmp_path / "kept"
    row = bench_end_to_end(path, out_dir=kept)
    # The results stay for `segwalk compare`; a second run into them is refused (it would time a resume).
    assert (kept / "trials.parquet").exists() and row["results_dir"] == str(kept)
    with pytest.raises(FileExistsError, match="exists"):
        bench_end_to_end(path, out_dir=kept)
    with pytest.raises(FileExistsError, match="end-to-end-out"):  # before any row of the bench runs
        run_bench(BenchSettings(segments=(2,), end_to_end=str(path), end_to_end_out=str(kept)), None, log=print)
    assert row["row"] == "e_end_to_end" and row["results_complete"] and row["diverged"] == 0
    assert row["trials"] == 6 and row["env_steps"] == 6 * 500  # 2 cases x 3 trials x 1 s at 2 ms
    assert row["padded_env_steps"] == 2 * 4 * 500  # one chunk of 4 per case (3 real + 1 padding)
    assert row["steps_per_s"] == pytest.approx(row["env_steps"] / row["wall_s"], rel=1e-12)
    assert row["n_segments"] == [2] and row["terrain"] == "flat,rough" and row["compiled_simulators"] == 1
    # The kernel share: kernel seconds for those steps over the wall time, from rows (a) at the batch.
    kernel = [{"row": "a_engine", "n_segments": 2, "batch": 4, "steps_per_s": 1000.0}]
    assert kernel_share(row, kernel) == pytest.approx(3.0 / row["wall_s"])
    assert kernel_share(row, [{**kernel[0], "batch": 8}]) is None  # no row (a) at its batch
    solver = {"iterations": row["physics"]["iterations"], "contact_cap": row["physics"]["contact_cap"]}
    assert kernel_share(row, kernel, solver) == pytest.approx(3.0 / row["wall_s"])
    assert kernel_share(row, kernel, {**solver, "iterations": 2}) is None  # rows (a) of another solver
    shipped = dataclasses.asdict(robot_config(BenchSettings(), 2).physics)  # what run_bench passes
    assert kernel_share(row, kernel, shipped) == pytest.approx(3.0 / row["wall_s"])
    assert kernel_share(row, kernel, {**shipped, "flex_armature": 1e-3}) is None


def test_a_row_below_an_earlier_peak_has_no_memory_figure():
    """The allocator's peak is the process's: a row that did not raise it reports none, not the
    earlier row's (the 2026-12-22 feet-only row showed the body-contact row's 1,766 kB)."""
    from segwalk_mjx.bench.bench import _row_peak

    assert _row_peak(None, 8_000, 4) == 2_000  # the first row
    assert _row_peak(8_000, 12_000, 4) == 3_000  # a row that set a new peak
    assert _row_peak(12_000, 12_000, 4) is None  # one that stayed below it
    assert _row_peak(None, None, 4) is None  # a backend without memory stats (CPU)

"""`segwalk bench` on CPU at its smallest: every row of the table, rates that follow from the
recorded step counts and times, ratios that follow from the rows, and the card and commit the
numbers belong to."""

import json
import re
import subprocess
from pathlib import Path

import pytest

from segwalk_mjx.bench.__main__ import main

pytestmark = pytest.mark.slow
ROWS = {"a_engine", "a_engine_feet_only", "b_bare_mjx_step", "c_cpu_mujoco_rollout", "d_cpu_reference_fsm"}


def test_bench_record_is_complete_and_consistent(tmp_path, capsys):
    import jax

    out = tmp_path / "bench.json"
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

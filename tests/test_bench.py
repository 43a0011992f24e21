"""`segwalk bench --quick` on CPU: every row of the table, the ratios and the JSON record."""

import json

from segwalk_mjx.bench.__main__ import main


def test_quick_bench_produces_the_full_table(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["--quick", "--out", str(out)]) == 0
    record = json.loads(out.read_text())
    rows = {r["row"] for r in record["rows"]}
    assert rows == {"a_engine", "a_engine_feet_only", "b_bare_mjx_step", "c_cpu_mujoco_rollout", "d_cpu_reference_fsm"}
    assert all(r["steps_per_s"] > 0 and r["diverged"] == 0 for r in record["rows"])
    (ratio,) = record["ratios"]
    assert ratio["vs_bare_mjx"] > 0 and ratio["vs_cpu_rollout"] > 0 and ratio["vs_cpu_reference"] > 0
    assert record["device"] and record["versions"]["mujoco"]
    printed = capsys.readouterr().out
    assert "| N | terrain | row |" in printed and "/ bare mjx.step" in printed

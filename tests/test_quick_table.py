"""The README's main job gives the same table on CPU as when this golden was recorded: a guard
for refactors (module splits, time blocks, new parameters) that must not move a number.

Bit for bit only on the machine and version set that recorded it (``quick_cpu_table.machine.json``):
the walk is chaotic, so the float round-off of another CPU's instruction set moves single trials by
a few percent (measured between two Xeon hosts of the project, identical code: per-trial speed up to
3%, heading drift up to 85%, per-terrain medians of speed, period, lock time and height within
1.5%). Elsewhere (CI) the test checks what does not depend on round-off: every event count per
terrain within one trial and the per-terrain medians of the well-conditioned statistics within
``MEDIAN_RTOL``.

A deliberate change of the physics, the controller or a metric moves it; regenerate with
``SEGWALK_UPDATE_GOLDEN=1 pytest tests/test_quick_table.py`` and say why in the commit.
"""

import json
import os
import platform
import subprocess
import sys
from hashlib import sha256
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytestmark = pytest.mark.slow  # 16 trials of 20 s on CPU (about 1.5 min on 2 cores)

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).with_name("data") / "quick_cpu_table.csv"
GOLDEN_MACHINE = GOLDEN.with_suffix(".machine.json")
EXACT = ["trial_id", "case_id", "terrain", "diverged", "fell", "traversed", "phase_ok", "metrics_ok"]
EVENTS = ["diverged", "fell", "traversed", "phase_ok", "metrics_ok"]
CLOSE = [
    "speed_mps",
    "period_s",
    "lock_time_periods",
    "steady_error_mean_rad",
    "heading_drift_rad",
    "height_mean_m",
    "roll_maxabs_rad",
    "contact_fraction",
    "progress_m",
]
# Per-terrain medians on another machine: 3x the largest spread measured between two hosts (1.4%,
# lock time); heading drift, steady error and roll are left out (small numbers dominated by chaos).
MEDIAN_RTOL = 0.05
MEDIANS = ["speed_mps", "period_s", "lock_time_periods", "height_mean_m", "contact_fraction", "progress_m"]


def machine_fingerprint() -> dict:
    """What the float round-off of a CPU run depends on: the CPU's model and instruction set, the
    numeric libraries' versions."""
    cpu = {}
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "flags") and key.strip() not in cpu:
                cpu[key.strip()] = value.strip()
    return {
        "machine": platform.machine(),
        "cpu_model": cpu.get("model name", platform.processor()),
        "cpu_flags_sha256": sha256(cpu.get("flags", "").encode()).hexdigest()[:16],
        "versions": {name: version(name) for name in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy")},
    }


def assert_bit_identical(table: pd.DataFrame, golden: pd.DataFrame) -> None:
    for column in EXACT:
        assert table[column].astype(str).tolist() == golden[column].astype(str).tolist(), column
    for column in CLOSE:
        # The tolerance only absorbs CSV round-off.
        np.testing.assert_allclose(
            table[column].to_numpy(float), golden[column].to_numpy(float), rtol=1e-12, atol=0, err_msg=column
        )


def assert_same_statistics(table: pd.DataFrame, golden: pd.DataFrame) -> None:
    for column in ["trial_id", "case_id", "terrain"]:
        assert table[column].astype(str).tolist() == golden[column].astype(str).tolist(), column
    for terrain, rows in golden.groupby("terrain"):
        ours = table[table["terrain"] == terrain]
        for column in EVENTS:
            counts = int(ours[column].astype(bool).sum()), int(rows[column].astype(bool).sum())
            assert abs(counts[0] - counts[1]) <= 1, f"{terrain} {column}: {counts[0]} now, {counts[1]} in the golden"
        for column in MEDIANS:
            now, then = np.nanmedian(ours[column].to_numpy(float)), np.nanmedian(rows[column].to_numpy(float))
            assert now == pytest.approx(then, rel=MEDIAN_RTOL), f"{terrain} median {column}: {now} now, {then} then"


def test_quick_sweep_table_is_unchanged(tmp_path):
    # As the README runs it: a fresh process, so that JAX starts with the engine's CPU flags
    # (in this process an earlier test may have started it with others, and the round-off moves).
    cmd = [sys.executable, "-m", "segwalk_mjx.cli", "run", str(ROOT / "sweeps" / "quick.toml")]
    res = subprocess.run([*cmd, "--out", str(tmp_path / "quick"), "--no-progress"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    table = pd.read_parquet(tmp_path / "quick" / "trials.parquet")[EXACT + CLOSE].sort_values("trial_id")
    if os.environ.get("SEGWALK_UPDATE_GOLDEN") == "1":
        GOLDEN.parent.mkdir(exist_ok=True)
        table.to_csv(GOLDEN, index=False, float_format="%.17g")
        GOLDEN_MACHINE.write_text(json.dumps(machine_fingerprint(), indent=2) + "\n")
    golden = pd.read_csv(GOLDEN)
    assert len(table) == len(golden) == 16
    if json.loads(GOLDEN_MACHINE.read_text()) == machine_fingerprint():
        assert_bit_identical(table, golden)
    else:
        assert_same_statistics(table, golden)


def test_cross_machine_check_accepts_another_hosts_table_and_rejects_a_changed_gait():
    """The check used off the recording machine, on two real tables of identical code from two
    hosts (``compare_host_a.csv``, ``compare_host_b.csv``: the quick job's table as the golden
    held it before head_sync_delay became 0.3 s, and another host's), and on a table whose gait
    changed."""
    golden = pd.read_csv(GOLDEN.with_name("compare_host_a.csv"))
    other_host = pd.read_csv(GOLDEN.with_name("compare_host_b.csv"))
    with pytest.raises(AssertionError):
        assert_bit_identical(other_host, golden)
    assert_same_statistics(other_host, golden)
    slower = other_host.assign(speed_mps=other_host["speed_mps"] * 0.9)
    with pytest.raises(AssertionError, match="median speed_mps"):
        assert_same_statistics(slower, golden)
    one_more_fall = other_host.copy()
    flat = one_more_fall.index[one_more_fall["terrain"] == "flat"][:2]
    one_more_fall.loc[flat, "fell"] = ~one_more_fall.loc[flat, "fell"].astype(bool)
    with pytest.raises(AssertionError, match="flat fell"):
        assert_same_statistics(one_more_fall, golden)

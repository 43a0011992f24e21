"""The README's main job gives the same table on CPU as when this golden was recorded: a guard
for refactors (module splits, time blocks, new parameters) that must not move a number.

A deliberate change of the physics, the controller or a metric moves it; regenerate with
``SEGWALK_UPDATE_GOLDEN=1 pytest tests/test_quick_table.py`` and say why in the commit.
"""

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytestmark = pytest.mark.slow  # 16 trials of 20 s on CPU (about 1.5 min on 2 cores)

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).with_name("data") / "quick_cpu_table.csv"
EXACT = ["trial_id", "case_id", "terrain", "diverged", "fell", "traversed", "phase_ok", "metrics_ok"]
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


def test_quick_sweep_table_is_unchanged(tmp_path):
    from segwalk_mjx.sweep.config import load_sweep
    from segwalk_mjx.sweep.engine import run_sweep

    sweep_file = ROOT / "sweeps" / "quick.toml"
    run_sweep(load_sweep(sweep_file), tmp_path / "quick", progress=False, log=lambda msg: None)
    table = pd.read_parquet(tmp_path / "quick" / "trials.parquet")[EXACT + CLOSE].sort_values("trial_id")
    if os.environ.get("SEGWALK_UPDATE_GOLDEN") == "1":
        GOLDEN.parent.mkdir(exist_ok=True)
        table.to_csv(GOLDEN, index=False, float_format="%.17g")
    golden = pd.read_csv(GOLDEN)
    assert len(table) == len(golden) == 16
    for column in EXACT:
        assert table[column].astype(str).tolist() == golden[column].astype(str).tolist(), column
    for column in CLOSE:
        # Bit-identical on one machine and version set; the tolerance only absorbs CSV round-off.
        np.testing.assert_allclose(
            table[column].to_numpy(float), golden[column].to_numpy(float), rtol=1e-12, atol=0, err_msg=column
        )

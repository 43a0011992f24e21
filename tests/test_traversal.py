"""Whole traversals on CPU: hexapods cross the smooth hill and the stairs through the sweep engine.

The hill (2.4 m foot to foot, +-13.3 degrees) starts 0.5-0.7 m ahead; a trial counts as
``traversed`` when the body centroid ends past ``feature_end("hill")`` = 3.1 m. 45 s at the
hexapod's 0.1 m/s on flat ground is enough to cross it. One compile of one shape (about 25 s)
plus 4 trials x 22,500 steps. The stairs (10 up, a landing, 10 down) end by 4.7 m; 70 s, 8
trials x 35,000 steps (about 3 minutes on 2 cores).
"""

import os

import numpy as np
import pandas as pd
import pytest

from segwalk_mjx.sweep.config import sweep_from_dict
from segwalk_mjx.sweep.engine import run_sweep
from segwalk_mjx.sweep.runtime import Runtime
from segwalk_mjx.terrain.generators import feature_end

pytestmark = pytest.mark.slow  # 45 s hill trials

HILL_SWEEP = {
    "sweep": {"name": "hill-cpu", "seed": 3, "trials": 4, "chunk_size": 4, "duration_s": 45.0},
    "robot": {"segments": [3]},
    "terrain": {"kinds": ["hill"]},
    "metrics": {"calibration_trials": 4},
    "output": {"timeseries_trials": 0},
}


@pytest.fixture(scope="module")
def hill_table(tmp_path_factory):
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    out = tmp_path_factory.mktemp("hill") / "run"
    run_sweep(sweep_from_dict(HILL_SWEEP), out, runtime=Runtime(device="cpu"), progress=False, log=lambda _: None)
    return pd.read_parquet(out / "trials.parquet")


def test_traversed_means_the_body_passed_the_feature(hill_table):
    t = hill_table
    assert {"traversed", "progress_m"} <= set(t.columns)
    assert not t["diverged"].any()
    # progress is centroid travel; a trial that started near x = 0.1 m and crossed ended past 3.1 m
    crossed = t["traversed"].to_numpy(bool)
    assert (t["progress_m"].to_numpy()[crossed] > feature_end("hill") - 0.2).all()
    assert (t["progress_m"].to_numpy()[~crossed] < feature_end("hill")).all()


def test_a_hexapod_crosses_the_hill(hill_table):
    """Some hexapods climb the hill and come down again; many tip over on the uphill.

    At 1,000 GPU trials (docs/results/paper_gpu/) 64% of hexapods crossed the hill and 29% fell;
    these 4 seeded trials (run alone, with the CPU determinism flag): 2 crossed, 2 fell 0.5-0.6 m
    in, on the first slope.
    """
    t = hill_table
    crossed = t["traversed"].to_numpy(bool) & ~t["fell"].to_numpy(bool)
    assert crossed.sum() >= 1, t[["trial_id", "progress_m", "traversed", "fell"]].to_string()
    assert np.nanmedian(t["speed_mps"]) > 0.0


# Table I on the stairs: 25% of hexapods succeed at 1,000 GPU trials (docs/results/paper_gpu/).
# Which of these 8 cross depends on the CPU's rounding (chaotic contact dynamics): with JAX started
# before the sweep could add the CPU determinism flag, as in the full test suite, trials 1, 4 and 7
# cross; with the flag (this test alone), trials 0 and 7 (both walk off the grid after crossing).
# Where the rounding differs again, the chance that none of 8 crosses is 10% at the GPU run's 25%.
STAIRS_SWEEP = {
    "sweep": {"name": "stairs-cpu", "seed": 2024, "trials": 8, "chunk_size": 8, "duration_s": 70.0},
    "robot": {"segments": [3]},
    "terrain": {"kinds": ["stairs"]},
    "metrics": {"calibration_trials": 8},
    "output": {"timeseries_trials": 0},
}


def test_a_hexapod_crosses_the_stairs(tmp_path):
    """Up ten risers, over the landing and down ten (centroid travel past 4.6 m); the others fall
    on the way up, within 1.2 m, or walk off the grid."""
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    out = tmp_path / "run"
    run_sweep(sweep_from_dict(STAIRS_SWEEP), out, runtime=Runtime(device="cpu"), progress=False, log=lambda _: None)
    t = pd.read_parquet(out / "trials.parquet")
    assert not t["diverged"].any()
    crossed = t["traversed"].to_numpy(bool) & ~t["fell"].to_numpy(bool)
    assert crossed.sum() >= 1, t[["trial_id", "progress_m", "traversed", "fell"]].to_string()
    assert (t["progress_m"].to_numpy()[crossed] > feature_end("stairs") - 0.2).all()

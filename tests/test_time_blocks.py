"""Compiled time blocks: trial lengths that share a block share one compilation, and a rollout
run as blocks is the rollout run whole (bit for bit on CPU)."""

import json

import numpy as np
import pytest

from segwalk_mjx.control.params import ControllerParams
from segwalk_mjx.sweep.config import sweep_from_dict
from segwalk_mjx.sweep.runtime import group_simulator
from segwalk_mjx.terrain.kinds import TERRAIN_CODES


def _sweep(durations: dict, default=1.0, **sweep):
    return sweep_from_dict(
        {
            "sweep": {"name": "blocks", "trials": 2, "chunk_size": 2, "duration_s": default, **sweep},
            "terrain": {"kinds": ["flat", "hill"], "duration_s": durations},
            "output": {"timeseries_trials": 2, "timeseries_every": 1},
            "metrics": {"transient_s": 0.2, "calibration_trials": 2},
        }
    )


def test_the_paper_lengths_share_a_five_second_block():
    paper = sweep_from_dict(
        {
            "sweep": {"duration_s": 20.0},
            "robot": {"segments": [3, 8]},
            "terrain": {"kinds": ["flat", "hill", "stairs"], "duration_s": {"hill": 45.0, "stairs": 70.0}},
        }
    )
    # 20, 45 and 70 s at 25 Hz: 500, 1125 and 1750 samples, greatest common length 125 (5 s).
    assert paper.time_block(3) == paper.time_block(8) == 125 and paper.compiled_simulators() == 2
    sims = {id(group_simulator(paper, key, 8)) for key in paper.group_keys() if key[0] == 3}
    assert len(sims) == 1  # one Simulator (one compilation) for the three lengths


def test_one_length_or_a_short_common_block_compiles_the_whole_rollout():
    assert _sweep({}).time_block(3) == 0  # a single length
    assert _sweep({"hill": 1.04}).time_block(3) == 0  # 25 and 26 samples: a 1-sample block
    shared = _sweep({"hill": 3.0})
    assert shared.time_block(3) == 25
    a, b = (group_simulator(shared, key, 8) for key in shared.group_keys())
    assert a is b and a.time_block == 25


@pytest.mark.slow
def test_a_sweep_of_two_lengths_matches_whole_rollouts(tmp_path):
    """Through the engine: the kept series of every trial equal a whole-length rollout of it."""
    from segwalk_mjx.sim.rollout import trial_keys
    from segwalk_mjx.sim.simulator import Simulator
    from segwalk_mjx.sweep.engine import run_sweep
    from segwalk_mjx.sweep.store import ResultsDir

    sweep = _sweep({"hill": 2.0})  # flat 1 s (25 samples), hill 2 s (50): one block of 25
    run_sweep(sweep, tmp_path / "run", progress=False, nan_trial_ids=[3], log=lambda msg: None)
    block = json.loads((tmp_path / "run" / "manifest.json").read_text())["runtime"]["batch_block"]["3"]
    shared = group_simulator(sweep, (3, 1.0), block)  # the engine's own (cached per process)
    assert shared.time_block == 25 and shared.compile_count() == 2  # start + block, nothing else
    store = ResultsDir(tmp_path / "run")
    for case in sweep.cases:
        whole = Simulator(sweep.sim_config(case.n_segments, case.duration_s))
        ids = np.arange(case.first_trial, case.first_trial + 2)
        codes = np.full(2, TERRAIN_CODES[case.terrain], np.int32)
        ref = whole.rollout(trial_keys(sweep.seed, ids), ControllerParams(), codes, nan_mask=ids == 3)
        for i, tid in enumerate(ids):
            saved = store.read_timeseries(int(tid))
            assert saved["yaw"].shape[0] == round(case.duration_s * 25)
            for field in ("seg_pos", "yaw", "roll", "leg_code", "diverged_series"):
                np.testing.assert_array_equal(saved[field], ref[field][i], err_msg=f"{field} of trial {tid}")
            assert int(saved["diverged_step"]) == int(ref["diverged_step"][i])
    assert int(store.read_timeseries(3)["diverged_step"]) == 0  # the forced divergence came through


def test_a_length_off_the_block_is_refused():
    from segwalk_mjx.sim.rollout import trial_keys
    from segwalk_mjx.sim.simulator import Simulator

    sim = group_simulator(_sweep({"hill": 3.0}), (3, 1.0), 8)
    with pytest.raises(ValueError, match="multiple of time_block=25"):
        sim.launch(trial_keys(0, np.arange(2)), ControllerParams(), np.zeros(2, np.int32), n_samples=30)
    whole = Simulator(sim.cfg)  # no time block: only its own length
    with pytest.raises(ValueError, match="differs from cfg.n_samples"):
        whole.launch(trial_keys(0, np.arange(2)), ControllerParams(), np.zeros(2, np.int32), n_samples=50)

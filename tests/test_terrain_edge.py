"""A trial that walks off the heightfield ends where it left it: its rows are taken on the
samples before, it is not called diverged, and trials that stayed are untouched."""

import numpy as np
import pandas as pd
import pytest

from segwalk_mjx.sweep import engine, runner
from segwalk_mjx.sweep.config import load_sweep
from segwalk_mjx.sweep.runtime import group_simulator
from segwalk_mjx.sweep.store import ResultsDir
from segwalk_mjx.sweep.terrain_edge import EDGE_MARGIN, leave_samples, truncate_obs
from segwalk_mjx.terrain.grid import DEFAULT_GRID, TerrainGrid


def test_leave_samples_finds_the_first_sample_near_any_edge():
    grid = TerrainGrid(x_min=-1.0, x_max=4.0, y_half=2.0)
    pos = np.zeros((4, 6, 2, 3))
    pos[1, 3:, 1, 1] = 2.0 - EDGE_MARGIN + 0.01  # one segment near the side edge from sample 3
    pos[2, :, :, 0] = np.nan  # a diverged trial's frames never count
    pos[2, 5, 0, 0] = 4.0 - EDGE_MARGIN + 0.01  # the far end, at sample 5
    pos[3, 2:, :, 0] = -1.0 + EDGE_MARGIN - 0.01  # behind the start
    pos[0, :, :, 1] = 2.0 - EDGE_MARGIN - 0.01  # close, but not within the margin
    assert leave_samples(pos, grid).tolist() == [-1, 3, 5, 2]


def test_truncate_obs_cuts_the_sample_axis_only():
    obs = {"time": np.arange(5.0), "seg_pos": np.zeros((2, 5, 3, 3)), "diverged": np.zeros(2, bool)}
    cut = truncate_obs(obs, 3)
    assert cut["time"].tolist() == [0.0, 1.0, 2.0] and cut["seg_pos"].shape == (2, 3, 3, 3)
    assert cut["diverged"].shape == (2,)


TINY = """
[sweep]
name = "edge"
seed = 5
trials = 3
chunk_size = 3
duration_s = 6.0
[robot]
segments = 3
[terrain]
kinds = ["flat"]
[metrics]
transient_s = 1.0
calibration_trials = 3
"""


@pytest.mark.slow  # one short CPU rollout of 3 hexapods
def test_a_trial_off_the_grid_ends_there_and_the_others_are_unchanged(tmp_path):
    sweep_file = tmp_path / "edge.toml"
    sweep_file.write_text(TINY)
    sweep = load_sweep(sweep_file)
    store = ResultsDir(tmp_path / "out")
    store.create()
    manifest = engine.start_results_dir(sweep, store, sweep_text=TINY)
    run = runner._Run(sweep, store, manifest, nan_trial_ids=(), progress=False, log=print)
    ids = np.arange(3)
    obs = run.simulate(group_simulator(sweep, (3, 6.0), None), ids)
    run.fit_phaser(0, [run.trial_obs(obs, i) for i in ids])
    before = run.summarize(ids, obs)

    # Trial 1 is carried past the side edge from sample k on, as a robot walking off would be;
    # trial 2 diverges (its physics) before it would have left.
    k = int(np.searchsorted(obs["time"], 4.0))
    moved = {key: np.array(value, copy=True) for key, value in obs.items()}
    for key in ("seg_pos", "foot_pos"):
        moved[key][1, k:, ..., 1] += DEFAULT_GRID.y_half
        moved[key][2, k + 5 :, ..., 1] += DEFAULT_GRID.y_half
    moved["diverged_series"][2, k:] = True
    moved["diverged"][2] = True
    after = run.summarize(ids, moved)

    assert after["left_terrain"].tolist() == [False, True, False]
    assert after.loc[1, "left_terrain_s"] == pytest.approx(obs["time"][k])
    assert np.isnan(after.loc[0, "left_terrain_s"]) and np.isnan(after.loc[2, "left_terrain_s"])
    assert after["diverged"].tolist() == [False, False, True]  # trial 1 is not called diverged
    # The trial that stayed gets exactly the row it had; the one that left, the row of its
    # record up to the sample before it left.
    pd.testing.assert_series_equal(after.loc[0], before.loc[0])
    first_two = {key: (value if key == "time" else np.asarray(value)[:2]) for key, value in obs.items()}
    alone = run.summarize(ids[:2], truncate_obs(first_two, k))
    for column in ("speed_mps", "lock_time_periods", "period_s", "height_mean_m", "progress_m", "fell"):
        assert after.loc[1, column] == pytest.approx(alone.loc[1, column], rel=1e-12, nan_ok=True)
    x = obs["seg_pos"][1, :, :, 0].mean(axis=-1)
    assert after.loc[1, "progress_m"] == pytest.approx(x[k - 1] - x[0])
    assert np.isfinite(after.loc[1, "speed_mps"]) and not after.loc[1, "fell"]

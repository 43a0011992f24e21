"""The batched rollout on CPU: walking, fictive rhythm, per-trial terrain, divergence, no recompiles."""

import numpy as np

from segwalk_mjx.control.params import ControllerParams
from segwalk_mjx.model import dims
from segwalk_mjx.sim.rollout import trial_keys
from segwalk_mjx.terrain.generators import TERRAIN_CODES

BODY_LENGTH = 3 * dims.SEGMENT_SPACING  # m
HEADING_BOUND = 0.6  # rad, |heading change| over 10 s on flat ground


def heading(seg_pos):
    """Heading (rad) of the tail-to-head vector, shape (..., T)."""
    v = seg_pos[..., 0, :] - seg_pos[..., -1, :]
    return np.arctan2(v[..., 1], v[..., 0])


def adjacent_yaw_correlation(run, last=100):
    """Mean correlation of neighbouring segments' yaw angles over the last samples, shape (B,)."""
    y = run["yaw"][:, -last:]
    n = y.shape[-1]
    return np.array(
        [np.mean([np.corrcoef(y[b, :, i], y[b, :, i + 1])[0, 1] for i in range(n - 1)]) for b in range(len(y))]
    )


def test_flat_ground_walks_forward_straight_in_anti_phase(flat_run):
    centroid = flat_run["seg_pos"].mean(axis=2)  # (B, T, 3)
    forward = centroid[:, -1, 0] - centroid[:, 0, 0]
    assert (forward > BODY_LENGTH).all(), f"forward displacement {forward} m over 10 s"
    h = heading(flat_run["seg_pos"])
    assert (np.abs(h[:, -1] - h[:, 0]) < HEADING_BOUND).all(), f"heading change {h[:, -1] - h[:, 0]}"
    assert not flat_run["diverged"].any()
    height = centroid[:, :, 2] - flat_run["ground_z"]
    assert (height > 0.5 * dims.unloaded_height(dims.NOMINAL_STANCE_ROLL)).all(), "fell"
    # adjacent segments end near anti-phase (alternating tripod): yaw angles anti-correlated
    corr = adjacent_yaw_correlation(flat_run)
    assert (corr < -0.8).all(), corr


def test_floating_gives_fictive_rhythm_in_every_segment(floating_run):
    yc = floating_run["yaw_code"]  # (B, T, N)
    last = yc[:, -125:]  # last 5 s
    for b in range(yc.shape[0]):
        for i in range(yc.shape[2]):
            assert set(np.unique(last[b, :, i] % 4)) == {0, 1, 2, 3}, (b, i)
            cycles = np.sum(np.diff((last[b, :, i] // 4).astype(int)) != 0) / 2
            assert cycles >= 2, f"trial {b} segment {i}: {cycles} cycles in 5 s"
    # no ground: the robot floats in place (gravity 0), feet never touch
    assert not floating_run["contact"].any()
    drift = np.abs(floating_run["seg_pos"][:, -1].mean(1) - floating_run["seg_pos"][:, 0].mean(1))
    assert drift[:, 2].max() < 0.05
    assert (adjacent_yaw_correlation(floating_run) < -0.8).all()


def test_rough_terrain_trials_have_different_terrain_and_do_not_diverge(sim3, rough_run):
    keys = trial_keys(3, np.arange(4))
    h = np.asarray(sim3.terrain(keys, np.full(4, TERRAIN_CODES["rough"])))
    assert np.abs(h[0] - h[1]).max() > 0.05
    # the rollout saw those terrains: ground under the body differs between trials
    assert np.ptp(rough_run["ground_z"][:, 0]) > 1e-3
    assert not rough_run["diverged"].any()
    assert (rough_run["seg_pos"].mean(2)[:, -1, 0] - rough_run["seg_pos"].mean(2)[:, 0, 0]).mean() > 0.3


def test_parameters_and_terrain_change_without_recompiling(sim3, run_trials, flat_run, floating_run, rough_run):
    before = sim3.compile_count()
    assert before == 1
    slow = ControllerParams(psi_max=0.4, psi_thres=0.35, t_rise=0.2, t_fall=0.05, motor_max_speed=5.0)
    out = run_trials(sim3, "stairs", seed=9, params=slow)
    assert sim3.compile_count() == before
    # the new values took effect: smaller yaw amplitude
    assert np.abs(out["yaw"]).max() < 0.5 < np.abs(flat_run["yaw"]).max()


def test_nan_injected_trial_is_flagged_while_others_finish(sim3, run_trials, flat_run):
    mask = np.array([False, True, False, False])
    out = run_trials(sim3, "flat", seed=1, nan_mask=mask)
    np.testing.assert_array_equal(out["diverged"], mask)
    assert out["diverged_step"][1] == 0 and (out["diverged_step"][~mask] == -1).all()
    # the healthy trials are untouched by their neighbour: identical to the clean run
    np.testing.assert_array_equal(out["seg_pos"][~mask], flat_run["seg_pos"][~mask])
    assert np.isfinite(out["seg_pos"][~mask]).all()
    assert sim3.compile_count() == 1


def test_results_do_not_depend_on_batch_composition(sim3, run_trials, flat_run):
    # trial keys come from fold_in(root, trial_id): permuting trials permutes results exactly
    keys = trial_keys(1, np.array([2, 0, 3, 1]))
    out = sim3.rollout(keys, ControllerParams(), np.full(4, TERRAIN_CODES["flat"]))
    np.testing.assert_array_equal(out["seg_pos"], flat_run["seg_pos"][[2, 0, 3, 1]])

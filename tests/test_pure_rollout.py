"""The rollout is a pure function of (static config, batched model, params, keys, codes, heights),
usable with public API only, like ``mjx.step(m, d)``: jitted by the caller with the model passed
as an argument, it gives the Simulator's trajectories."""

import jax
import numpy as np

from segwalk_mjx.control.params import ControllerParams
from segwalk_mjx.model.builder import RobotConfig, build_model
from segwalk_mjx.sim.quiet_mjx import mjx
from segwalk_mjx.sim.rollout import SimConfig, batch_model, batched_axes, rollout, terrain_batch, trial_keys
from segwalk_mjx.sim.simulator import Simulator
from segwalk_mjx.terrain.generators import TERRAIN_CODES


def test_caller_jitted_rollout_matches_the_simulator():
    cfg = SimConfig(robot=RobotConfig(2), duration=0.4, obs_every=10)
    model = mjx.put_model(build_model(cfg.robot))
    keys = trial_keys(5, np.arange(3))
    codes = np.array([TERRAIN_CODES["flat"], TERRAIN_CODES["rough"], TERRAIN_CODES["stairs"]], np.int32)
    params = ControllerParams(*[np.full(3, v, np.float32) for v in ControllerParams()])
    nan_mask = np.array([False, False, True])

    heights = terrain_batch(cfg.robot.grid, keys, codes, params)
    batched = batch_model(model, cfg, heights, codes, params)
    axes = batched_axes(model)
    assert axes.hfield_data == 0 and axes.opt.gravity == 0 and axes.body_mass is None
    assert batched.hfield_data.shape[0] == 3 and batched.body_mass.shape == model.body_mass.shape

    step = jax.jit(rollout, static_argnums=0)
    obs, final = step(cfg, batched, params, keys, codes, heights, nan_mask)
    again, _ = step(cfg, batched, params, keys, codes, heights, nan_mask)
    assert np.array_equal(np.asarray(obs.yaw), np.asarray(again.yaw))  # no hidden state between calls

    ref = Simulator(cfg, batch_block=0).rollout(keys, params, codes, nan_mask=nan_mask)
    assert obs.yaw.shape == ref["yaw"].shape == (3, cfg.n_samples, 2)
    assert list(np.asarray(final.diverged)) == list(ref["diverged"]) == [False, False, True]
    # Model as a jit argument instead of closed-over constants: XLA may round differently.
    ok = ~ref["diverged"]
    for field in ("seg_pos", "yaw", "roll"):
        got = np.asarray(getattr(obs, field))[ok]
        np.testing.assert_allclose(got, ref[field][ok], rtol=0, atol=1e-4, err_msg=field)
    assert np.array_equal(np.asarray(obs.leg_code)[ok], ref["leg_code"][ok])

"""Shared fixtures: each model shape is compiled once per test session (CPU compile ~25 s)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from segwalk_mjx.control.params import ControllerParams  # noqa: E402
from segwalk_mjx.model.builder import RobotConfig  # noqa: E402
from segwalk_mjx.sim.rollout import SimConfig, trial_keys  # noqa: E402
from segwalk_mjx.sim.simulator import Simulator
from segwalk_mjx.terrain.generators import TERRAIN_CODES  # noqa: E402

BATCH = 4  # every rollout fixture uses this batch size, so the 3-segment rollout compiles once
WALK_SECONDS = 10.0


@pytest.fixture(scope="session")
def sim3():
    """3-segment simulator, 10 s rollouts, 25 Hz observations."""
    return Simulator(SimConfig(robot=RobotConfig(3), duration=WALK_SECONDS, obs_every=20))


def _run(sim, terrain, seed, nan_mask=None, params=None):
    keys = trial_keys(seed, np.arange(BATCH))
    params = ControllerParams() if params is None else params
    return sim.rollout(keys, params, np.full(BATCH, TERRAIN_CODES[terrain]), nan_mask=nan_mask)


@pytest.fixture(scope="session")
def flat_run(sim3):
    """4 trials from random initial phases on flat ground, paper-default parameters."""
    return _run(sim3, "flat", seed=1)


@pytest.fixture(scope="session")
def floating_run(sim3):
    return _run(sim3, "floating", seed=2)


@pytest.fixture(scope="session")
def rough_run(sim3):
    return _run(sim3, "rough", seed=3)


@pytest.fixture(scope="session")
def run_trials():
    return _run

"""Several devices: the trial axis sharded over 4 (forced host) devices gives the same results.

Controller states and divergence are identical; continuous outcomes agree to float32 round-off
grown by contact (XLA compiles a batch of 1 per device differently from a batch of 4, so the
last bit can differ; over 0.4 s with feet and body spheres the largest difference measured was
2.4e-4 m, hence 1e-3), and the raw "any touch force" flag may flip where a foot grazes the ground
(1 of 160 samples measured).
"""

import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.slow  # sweeps on forced host devices

SCRIPT = textwrap.dedent(
    """
    import os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    os.environ["JAX_PLATFORMS"] = "cpu"
    import jax, numpy as np
    from segwalk_mjx.control.params import ControllerParams
    from segwalk_mjx.model.builder import RobotConfig
    from segwalk_mjx.sim.rollout import SimConfig, trial_keys
    from segwalk_mjx.sim.simulator import Simulator
    assert len(jax.devices()) == 4, jax.devices()
    sim = Simulator(SimConfig(robot=RobotConfig(2), duration=0.4, obs_every=20))
    keys = trial_keys(5, np.arange(4))
    codes = np.array([1, 2, 1, 2])  # flat and rough: contact-rich but not chaotic over 0.4 s
    one = sim.rollout(keys, ControllerParams(), codes)
    four = sim.rollout(keys, ControllerParams(), codes, devices=jax.devices())
    for k in one:
        a, b = np.asarray(one[k]), np.asarray(four[k])
        if a.dtype.kind == "b" and k == "contact":
            # touch force > 0 flips on round-off at the instant a foot grazes the ground
            assert np.mean(a != b) <= 0.02, (k, np.mean(a != b))
        elif a.dtype.kind in "biu":
            np.testing.assert_array_equal(a, b, err_msg=k)
        else:
            np.testing.assert_allclose(a, b, atol=1e-3, rtol=0, err_msg=k)
    print("IDENTICAL", one["seg_pos"].shape)
    """
)


def test_sharded_rollout_equals_single_device():
    res = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "IDENTICAL" in res.stdout


SWEEP = """
[sweep]
name = "two_devices"
seed = 3
trials = 4
chunk_size = 2
duration_s = 2.0
[robot]
segments = [3]
[terrain]
kinds = ["flat"]
[metrics]
transient_s = 0.5
calibration_trials = 2
"""


def _run_cpu(sweep, out, *extra, timeout, env=None):
    """`segwalk run SWEEP --out OUT --device cpu EXTRA...` in a subprocess."""
    cmd = [sys.executable, "-m", "segwalk_mjx.cli", "run", str(sweep), "--out", str(out), "--device", "cpu", *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)


def test_sweep_over_two_devices_gives_the_same_table(tmp_path):
    """`segwalk run --devices 2` hands whole chunks to each device: the table is bit-identical."""
    import os

    import pandas as pd

    sweep = tmp_path / "s.toml"
    sweep.write_text(SWEEP)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    for out, extra in (("one", []), ("two", ["--devices", "2"])):
        res = _run_cpu(sweep, tmp_path / out, "--no-progress", "--no-cache", *extra, timeout=900, env=env)
        assert res.returncode == 0, res.stderr[-3000:]
    a = pd.read_parquet(tmp_path / "one" / "trials.parquet")
    b = pd.read_parquet(tmp_path / "two" / "trials.parquet")
    pd.testing.assert_frame_equal(a, b)
    assert len(a) == 4


def test_devices_beyond_what_is_there_is_a_named_error(tmp_path):
    sweep = tmp_path / "s.toml"
    sweep.write_text(SWEEP)
    res = _run_cpu(sweep, tmp_path / "x", "--devices", "64", timeout=300)
    assert res.returncode == 2 and "--devices=64" in res.stderr

"""Several devices: the trial axis sharded over 4 (forced host) devices gives the same results.

Discrete outcomes (controller states, contacts, divergence) are identical; continuous ones agree
to float32 round-off (XLA compiles a batch of 1 per device differently from a batch of 4, so the
last bit can differ; over a short rollout that stays below 1e-5).
"""

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    os.environ["JAX_PLATFORMS"] = "cpu"
    import jax, numpy as np
    from segwalk_mjx.control.params import ControllerParams
    from segwalk_mjx.model.builder import RobotConfig
    from segwalk_mjx.sim.rollout import SimConfig, Simulator, trial_keys
    assert len(jax.devices()) == 4, jax.devices()
    sim = Simulator(SimConfig(robot=RobotConfig(2), duration=0.4, obs_every=20))
    keys = trial_keys(5, np.arange(4))
    codes = np.array([1, 2, 3, 4])
    one = sim.rollout(keys, ControllerParams(), codes)
    four = sim.rollout(keys, ControllerParams(), codes, devices=jax.devices())
    for k in one:
        a, b = np.asarray(one[k]), np.asarray(four[k])
        if a.dtype.kind in "biu":
            np.testing.assert_array_equal(a, b, err_msg=k)
        else:
            np.testing.assert_allclose(a, b, atol=1e-5, rtol=0, err_msg=k)
    print("IDENTICAL", one["seg_pos"].shape)
    """
)


def test_sharded_rollout_equals_single_device():
    res = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "IDENTICAL" in res.stdout

"""One delay conversion: the engine (float32, inside jit) and the reference count the same steps."""

import jax
import numpy as np
import pytest

from segwalk_mjx.control.params import ControllerParams, as_arrays, delay_steps
from segwalk_mjx.control.reference import ReferenceController
from segwalk_mjx.model.builder import PhysicsConfig, RobotConfig
from segwalk_mjx.sim.rollout import SimConfig, delays_in_steps

GRID = np.arange(400) * 0.0005  # s, the 0.5 ms grid in [0, 0.2): a quarter of it are ties at dt = 2 ms


@pytest.mark.parametrize("timestep, decimation", [(0.002, 1), (0.001, 4)])
def test_engine_and_reference_count_the_same_steps_on_a_delay_grid(timestep, decimation):
    cfg = SimConfig(robot=RobotConfig(2, physics=PhysicsConfig(timestep=timestep)), control_decimation=decimation)
    params = ControllerParams(t_rise=GRID, t_fall=GRID[::-1], head_sync_delay=GRID + 0.2)
    rise, fall, head = (
        np.asarray(x)
        for x in jax.jit(jax.vmap(lambda p: delays_in_steps(p, cfg.control_dt)))(as_arrays(params, len(GRID)))
    )
    # the reference sees python floats (a scalar setting) or float32 values (a sweep row)
    for cast in (float, lambda v: float(np.float32(v))):
        ref = [
            ReferenceController(
                [], ControllerParams(t_rise=cast(a), t_fall=cast(b), head_sync_delay=cast(c)), cfg.control_dt
            )
            for a, b, c in zip(params.t_rise, params.t_fall, params.head_sync_delay, strict=True)
        ]
        np.testing.assert_array_equal([r.rise_steps for r in ref], rise)
        np.testing.assert_array_equal([r.fall_steps for r in ref], fall)
        np.testing.assert_array_equal([r.head_steps for r in ref], head)
    # and the count is the intended one: delay / dt rounded, ties up (integers on the 0.5 ms grid)
    dt_half_ms = round(cfg.control_dt / 0.0005)
    expect = (np.arange(400) + dt_half_ms // 2) // dt_half_ms
    np.testing.assert_array_equal(rise, expect)
    np.testing.assert_array_equal(fall, expect[::-1])


def test_delay_steps_rejects_a_control_step_off_the_10us_grid():
    with pytest.raises(ValueError, match="multiple of 10 us"):
        delay_steps(0.1, 0.0020005)

"""Random initial phases: every segment starts at a random, self-consistent point of its cycle.

Per segment the yaw state is uniform over the 8 codes; the yaw angle, the lifted leg's state
and roll, the other leg's stance roll and the time already spent in the state follow from it:
| yaw phase | yaw angle | lifted leg | lifted roll |
| SYNC(s) | -s psi_max | STAND | stance roll |
| WAIT_RISE(s) | -s psi_max | RISE | uniform(stance roll, phi_up_thres) |
| SWING(s) | uniform(-s psi_max, s psi_thres) | READY | phi_up |
| WAIT_FALL(s) | s psi_max | FALL | uniform(phi_down + 0.3, phi_up) |
The other leg stands; stance rolls are uniform in [-0.9, -0.6] rad and are also the stance targets.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from segwalk_mjx.control import fsm
from segwalk_mjx.control.params import ControllerParams

STANCE_ROLL_RANGE = (-0.9, -0.6)  # rad


def sample_initial_phases(key: jax.Array, n_segments: int, params: ControllerParams, max_delay_steps):
    """Random controller state and joint angles of one robot.

    Returns (FSMState, yaw angles (N,) rad, roll angles (N, 2) rad).
    """
    k_code, k_frac, k_stance, k_steps = jax.random.split(key, 4)
    code = jax.random.randint(k_code, (n_segments,), 0, 8, dtype=jnp.int32)
    phase, d = code % 4, code // 4
    s = (1 - 2 * d).astype(jnp.float32)
    frac = jax.random.uniform(k_frac, (n_segments,))
    stance = jax.random.uniform(k_stance, (n_segments, 2), minval=STANCE_ROLL_RANGE[0], maxval=STANCE_ROLL_RANGE[1])
    steps = jax.random.randint(k_steps, (n_segments,), 0, jnp.maximum(max_delay_steps, 1), dtype=jnp.int32)

    yaw = jnp.select(
        [phase == fsm.SWING, phase == fsm.WAIT_FALL],
        [-s * params.psi_max + frac * s * (params.psi_thres + params.psi_max), s * params.psi_max],
        -s * params.psi_max,
    )
    lifted_state = jnp.array([fsm.STAND, fsm.RISE, fsm.READY, fsm.FALL], jnp.int32)[phase]
    lifted_stance = jnp.take_along_axis(stance, d[:, None], axis=1)[:, 0]
    lifted_roll = jnp.select(
        [phase == fsm.WAIT_RISE, phase == fsm.SWING, phase == fsm.WAIT_FALL],
        [
            lifted_stance + frac * (params.phi_up_thres - lifted_stance),
            jnp.full_like(frac, params.phi_up),
            params.phi_down + 0.3 + frac * (params.phi_up - params.phi_down - 0.3),
        ],
        lifted_stance,
    )
    is_lifted = jnp.arange(2)[None, :] == d[:, None]
    leg_code = jnp.where(is_lifted, lifted_state[:, None], fsm.STAND).astype(jnp.int32)
    roll = jnp.where(is_lifted, lifted_roll[:, None], stance)
    state = fsm.FSMState(code, steps, leg_code, stance.astype(jnp.float32))
    return state, yaw.astype(jnp.float32), roll.astype(jnp.float32)

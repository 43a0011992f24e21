"""Motor model, controller side: the trapezoidal velocity profile generator (JAX).

The profile's position is the setpoint (``ctrl``) of the model's servo, a torque-limited PD
(``kp (ctrl - q) - kv qdot`` clamped to the MX-64 stall torque) with back-EMF damping
``stall / no_load_speed`` on the joint: together the torque-speed envelope of a DC motor
(see ``segwalk_mjx.model.dims``). Same rule as ``reference.ReferenceProfile``, elementwise.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class ProfileState(NamedTuple):
    position: jax.Array  # (..., ) rad, current setpoint
    velocity: jax.Array  # (..., ) rad/s, setpoint velocity


def profile_step(state: ProfileState, goal, v_max, a_max, dt: float) -> ProfileState:
    """Advance every profile by one control step toward ``goal`` (rad)."""
    error = goal - state.position
    v_stop = a_max * dt * (jnp.sqrt(0.25 + 2.0 * jnp.abs(error) / (a_max * dt * dt)) - 0.5)
    v_des = jnp.sign(error) * jnp.minimum(v_max, v_stop)
    dv = jnp.clip(v_des - state.velocity, -a_max * dt, a_max * dt)
    v_new = state.velocity + dv
    p_new = state.position + v_new * dt
    land = ((goal - p_new) * error <= 0.0) & (jnp.abs(v_new) <= 2.0 * a_max * dt)
    p_new = jnp.where(land, goal, p_new)
    v_new = jnp.where(land, 0.0, v_new)
    return ProfileState(p_new.astype(jnp.float32), v_new.astype(jnp.float32))

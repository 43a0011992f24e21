"""The segmental controller as branch-free integer state arrays (JAX).

Same rules as the plain-Python reference (``segwalk_mjx.control.reference``), written with
``jnp.where`` only, for one robot; ``jax.vmap`` adds the trial axis. Shapes below: N segments,
leg axis 0 = left, 1 = right. Yaw codes: phase + 4 * d with phase SYNC 0, WAIT_RISE 1, SWING 2,
WAIT_FALL 3 and d = 0 for stroke direction s = +1, d = 1 for s = -1. Leg codes: STAND 0,
RISE 1, READY 2, FALL 3.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from segwalk_mjx.control.params import ControllerParams
from segwalk_mjx.model.dims import ROLL_CONTROL_RANGE

SYNC, WAIT_RISE, SWING, WAIT_FALL = 0, 1, 2, 3
STAND, RISE, READY, FALL = 0, 1, 2, 3
ROLL_TARGET_LOW, ROLL_TARGET_HIGH = ROLL_CONTROL_RANGE  # rad


class FSMState(NamedTuple):
    """Controller state of one robot."""

    yaw_code: jax.Array  # (N,) int32, phase + 4 * d
    yaw_steps: jax.Array  # (N,) int32, control steps spent in the current yaw state
    leg_code: jax.Array  # (N, 2) int32
    stance_target: jax.Array  # (N, 2) float32 rad, roll held in STAND


class Sensors(NamedTuple):
    yaw: jax.Array  # (N,) rad, yaw joint angle psi
    roll: jax.Array  # (N, 2) rad, roll joint angle phi
    contact: jax.Array  # (N, 2) bool


class Targets(NamedTuple):
    yaw: jax.Array  # (N,) rad
    roll: jax.Array  # (N, 2) rad


def fsm_step(state: FSMState, sensors: Sensors, params: ControllerParams, delays) -> tuple[FSMState, Targets]:
    """One synchronous control step of all segment FSMs (see the reference for the rules).

    ``delays``: (rise, fall, head) int32 scalars: T_rise, T_fall, head_sync_delay in control steps.
    """
    rise_steps, fall_steps, head_steps = delays
    n = state.yaw_code.shape[0]
    phase = state.yaw_code % 4
    d = state.yaw_code // 4  # 0: s = +1, 1: s = -1; also the index of the lifted leg
    s = 1 - 2 * d

    # 1. yaw transitions from the states at the start of the step.
    front_phase = jnp.roll(phase, 1)
    front_d = jnp.roll(d, 1)
    is_head = jnp.arange(n) == 0
    front_strokes_other_way = (front_phase != SYNC) & (front_d != d)
    lifted_leg_state = jnp.take_along_axis(state.leg_code, d[:, None], axis=1)[:, 0]
    head_may_go = is_head & (state.yaw_steps >= head_steps)
    go_sync = (phase == SYNC) & (head_may_go | (~is_head & front_strokes_other_way))
    go_rise = (phase == WAIT_RISE) & (lifted_leg_state == READY) & (state.yaw_steps >= rise_steps)
    go_swing = (phase == SWING) & (s * sensors.yaw >= params.psi_thres)
    go_fall = (phase == WAIT_FALL) & (lifted_leg_state == STAND) & (state.yaw_steps >= fall_steps)
    new_phase = jnp.where(
        go_sync, WAIT_RISE, jnp.where(go_rise, SWING, jnp.where(go_swing, WAIT_FALL, jnp.where(go_fall, SYNC, phase)))
    )
    new_d = jnp.where(go_fall, 1 - d, d)
    moved = go_sync | go_rise | go_swing | go_fall
    yaw_steps = jnp.where(moved, 0, state.yaw_steps + 1).astype(jnp.int32)
    yaw_code = (new_phase + 4 * new_d).astype(jnp.int32)

    # 2. leg transitions, seeing the new yaw state.
    leg_index = jnp.arange(2)[None, :]  # (1, 2)
    held_up = ((new_phase == WAIT_RISE) | (new_phase == SWING))[:, None] & (new_d[:, None] == leg_index)
    lifted_now = go_sync[:, None] & (d[:, None] == leg_index)
    leg = state.leg_code
    phi = sensors.roll
    fall_done = sensors.contact | (phi <= params.phi_down + params.fall_reach_tol)
    from_stand = jnp.where(lifted_now, RISE, STAND)
    from_rise = jnp.where(~held_up, FALL, jnp.where(phi > params.phi_up_thres, READY, RISE))
    from_ready = jnp.where(~held_up, FALL, READY)
    from_fall = jnp.where(lifted_now, RISE, jnp.where(fall_done, STAND, FALL))
    new_leg = jnp.select([leg == STAND, leg == RISE, leg == READY], [from_stand, from_rise, from_ready], from_fall)
    landed = (leg == FALL) & ~lifted_now & fall_done
    stance_target = jnp.where(
        landed, jnp.clip(phi - params.delta_phi, ROLL_TARGET_LOW, ROLL_TARGET_HIGH), state.stance_target
    )
    new_state = FSMState(yaw_code, yaw_steps, new_leg.astype(jnp.int32), stance_target.astype(jnp.float32))
    return new_state, targets_of(new_state, params)


def targets_of(state: FSMState, params: ControllerParams) -> Targets:
    """Yaw and roll targets (rad) read off a controller state."""
    phase = state.yaw_code % 4
    s = 1 - 2 * (state.yaw_code // 4)
    stroke_half = (phase == SWING) | (phase == WAIT_FALL)
    yaw = jnp.where(stroke_half, s * params.psi_max, -s * params.psi_max)
    leg = state.leg_code
    roll = jnp.where(leg == STAND, state.stance_target, jnp.where(leg == FALL, params.phi_down, params.phi_up))
    return Targets(yaw.astype(jnp.float32), roll.astype(jnp.float32))

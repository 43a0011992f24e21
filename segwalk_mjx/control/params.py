"""Per-trial parameters (paper Table I, motor and reconstruction knobs, rough-terrain height,
physical parameters of the robot) and ranges.

``ControllerParams`` is a pytree of arrays: every field may be a scalar (one setting) or carry a
leading trial axis (a sweep), and changing values never recompiles. ``validate`` enforces the
paper's ranges before any GPU work and names the parameter, the value and the allowed range.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from segwalk_mjx.errors import ParameterError  # re-exported: its old home
from segwalk_mjx.model import dims
from segwalk_mjx.terrain.kinds import HILL_MAX_SLOPE_DEG, ROUGH_Z_SCALE


class ControllerParams(NamedTuple):
    """Per-trial controller parameters. Each field: array of shape () or (B,)."""

    psi_max: object = 0.6  # rad, yaw stroke amplitude (Table I)
    psi_thres: object = 0.55  # rad, SWING ends when s * psi passes it (Table I)
    phi_up: object = -0.1  # rad, lifted leg roll target (Table I)
    phi_up_thres: object = -0.15  # rad, RISE -> READY when roll exceeds it (Table I)
    phi_down: object = -1.0  # rad, FALL roll target and lower limit (Table I)
    delta_phi: object = 0.6  # rad, touchdown offset (Table I)
    t_rise: object = 0.1  # s, minimum WAIT_RISE duration (Table I)
    t_fall: object = 0.1  # s, WAIT_FALL duration (Table I)
    motor_max_speed: object = dims.MX64_NO_LOAD_SPEED  # rad/s, profile cruise speed
    motor_max_accel: object = 60.0  # rad/s^2, profile acceleration (reconstruction)
    contact_threshold: object = 0.5  # N, foot touch force that counts as contact (reconstruction)
    fall_reach_tol: object = 0.05  # rad, FALL also ends when roll <= phi_down + this (reconstruction)
    # s, the head (no one in front) leaves SYNC after this (reconstruction): it must make the head
    # the slowest oscillator, delay > slowest follower's stroke - head's stroke = 0.87 - 0.66 s on
    # flat ground (docs/CONTROLLER.md); 0.3 s leaves every follower 0.1 s of SYNC wait.
    head_sync_delay: object = 0.3
    # Per-trial terrain knobs carried here so that sweeps treat them like any parameter.
    rough_z_scale: object = ROUGH_Z_SCALE  # m, peak-to-peak height of rough terrain (terrain.generators docstring)
    rough_corr_length: object = (
        dims.SEGMENT_SPACING
    )  # m, rough terrain correlation length ("frequency ~ segment length")
    hill_slope_deg: object = HILL_MAX_SLOPE_DEG  # degrees, the hill's steepest slope, up and down (paper: 13.3)
    stair_riser: object = dims.STAIR_RISER  # m, height of each of the 10 steps up and 10 down (paper: 0.04)
    # Physical parameters, written per trial into the batched mjx.Model (sim/physical.py); the
    # defaults are what model/builder.py bakes into RobotConfig(), so a sweep that names none
    # of them simulates the robot it always did (docs/MODEL.md, "Per-trial physical parameters").
    foot_friction: object = 1.0  # -, sliding friction of every terrain contact (PhysicsConfig.friction)
    servo_kp: object = dims.DEFAULT_KP  # N m/rad, servo position gain (all 3N servos)
    servo_kv: object = dims.DEFAULT_KV  # N m s/rad, servo velocity gain on top of back-EMF damping
    torque_limit: object = dims.MX64_STALL_TORQUE  # N m, servo force range +-this (MX-64 holding torque)
    flex_stiffness: object = dims.DEFAULT_FLEX_STIFFNESS  # N m/rad, each compliant leg hinge (10% sag criterion)
    backbone_stiffness: object = dims.BACKBONE_PITCH_STIFFNESS  # N m/rad, each passive backbone pitch joint
    payload_kg: object = 0.0  # kg, total payload, split evenly over the N backbone bodies at their centres of mass


PARAM_NAMES = ControllerParams._fields

# Allowed ranges; bounds may reference other parameters by name. (low, low_open, high, high_open)
_RANGES = {
    "psi_max": (1e-3, False, 0.6, False),
    "psi_thres": ("-psi_max", True, "psi_max", True),
    "phi_up": (-1.0, False, 0.0, False),
    "phi_up_thres": (-1.0, False, "phi_up", True),
    "phi_down": (-1.0, False, "phi_up_thres", True),
    "delta_phi": (0.0, False, 1.0, False),
    "t_rise": (0.0, False, 10.0, False),
    "t_fall": (0.0, False, 10.0, False),
    "motor_max_speed": (0.1, False, 1.5 * dims.MX64_NO_LOAD_SPEED, False),
    "motor_max_accel": (1.0, False, 1000.0, False),
    "contact_threshold": (0.0, True, 100.0, False),
    "fall_reach_tol": (0.0, False, 0.5, False),
    "head_sync_delay": (0.0, False, 10.0, False),
    "rough_z_scale": (0.0, False, 0.5, False),
    "rough_corr_length": (0.025, False, 2.0, False),
    "hill_slope_deg": (0.0, False, 35.0, False),
    "stair_riser": (0.0, False, 0.05, False),
    "foot_friction": (0.0, False, 5.0, False),
    "servo_kp": (0.0, True, 200.0, False),
    "servo_kv": (0.0, False, 2.0, False),
    "torque_limit": (0.0, True, 15.0, False),
    "flex_stiffness": (0.1, False, 20.0, False),
    "backbone_stiffness": (0.0, False, 200.0, False),
    "payload_kg": (0.0, False, 10.0, False),
}
# Notes on the printed Table I ranges: psi_max is printed [-0.6, 0.6]; a non-positive amplitude
# leaves psi_thres no room, so we require (0, 0.6]. delta_phi is printed [0, phi_down), which
# cannot hold for phi_down < 0; we read it as at most the width of the roll range, [0, 1].
# Physical bounds keep the explicit-Euler step stable at dt = 2 ms with margin (docs/MODEL.md):
# a servo on its 0.004 kg m^2 armature stays below sqrt(200 / 0.004) dt = 0.45, a compliant hinge
# on 1e-4 kg m^2 below sqrt(20 / 1e-4) dt = 0.9, and kv dt / I below 1; the torque limit stays
# within twice the MX-64's 7.3 N m, the payload within 10 kg (about 20 segment masses).
# Terrain bounds: the heightfield's elevation range (TerrainGrid.z_max = 0.5 m) must hold the
# hill top (HILL_LENGTH tan(35 deg) / 4 = 0.42 m) and the ten risers (10 x 0.05 m).

RANGE_TEXT = {
    "psi_max": "(0, 0.6] rad",
    "psi_thres": "(-psi_max, psi_max) rad",
    "phi_up": "[-1.0, 0] rad",
    "phi_up_thres": "[-1.0, phi_up) rad",
    "phi_down": "[-1.0, phi_up_thres) rad",
    "delta_phi": "[0, 1.0] rad",
    "t_rise": "[0, 10] s",
    "t_fall": "[0, 10] s",
    "motor_max_speed": f"[0.1, {1.5 * dims.MX64_NO_LOAD_SPEED:.2f}] rad/s",
    "motor_max_accel": "[1, 1000] rad/s^2",
    "contact_threshold": "(0, 100] N",
    "fall_reach_tol": "[0, 0.5] rad",
    "head_sync_delay": "[0, 10] s",
    "rough_z_scale": "[0, 0.5] m",
    "rough_corr_length": "[0.025, 2] m (one grid cell and up)",
    "hill_slope_deg": "[0, 35] degrees",
    "stair_riser": "[0, 0.05] m",
    "foot_friction": "[0, 5]",
    "servo_kp": "(0, 200] N m/rad",
    "servo_kv": "[0, 2] N m s/rad",
    "torque_limit": "(0, 15] N m",
    "flex_stiffness": "[0.1, 20] N m/rad",
    "backbone_stiffness": "[0, 200] N m/rad",
    "payload_kg": "[0, 10] kg",
}
# Terrain shape per trial (terrain/generators.py); with rough_z_scale and rough_corr_length the
# knobs of the terrain difficulty curves.
TERRAIN_SHAPE_PARAM_NAMES = ("hill_slope_deg", "stair_riser")
PHYSICAL_PARAM_NAMES = (
    "foot_friction",
    "servo_kp",
    "servo_kv",
    "torque_limit",
    "flex_stiffness",
    "backbone_stiffness",
    "payload_kg",
)


def _bound(spec, values):
    if isinstance(spec, str):
        neg = spec.startswith("-")
        v = values[spec.lstrip("-")]
        return -v if neg else v
    return spec


def validate(params: ControllerParams) -> ControllerParams:
    """Check every field against its range; raise ParameterError naming the first violations.

    Works on scalars and on per-trial arrays (every trial is checked). Returns ``params``.
    """
    # float32 arrays (what the device sees) are checked against float32 bounds, so that 0.6
    # stored as float32 (0.6000000238) still meets "<= 0.6".
    is32 = all(np.asarray(getattr(params, k)).dtype == np.float32 for k in PARAM_NAMES)
    dtype = np.float32 if is32 else np.float64
    values = {k: np.asarray(getattr(params, k), dtype=dtype) for k in PARAM_NAMES}
    errors = []
    for name in PARAM_NAMES:
        v = values[name]
        if not np.all(np.isfinite(v)):
            errors.append(f"{name}={v.tolist()} is not finite; allowed {RANGE_TEXT[name]}")
            continue
        lo_spec, lo_open, hi_spec, hi_open = _RANGES[name]
        lo, hi = dtype(_bound(lo_spec, values)), dtype(_bound(hi_spec, values))
        bad = (v <= lo if lo_open else v < lo) | (v >= hi if hi_open else v > hi)
        if np.any(bad):
            first = np.flatnonzero(np.atleast_1d(bad))[0]
            shown = np.atleast_1d(v)[first]
            where = f" (trial {first})" if v.ndim else ""
            errors.append(f"{name}={shown:g}{where} outside allowed range {RANGE_TEXT[name]}")
    if errors:
        raise ParameterError("; ".join(errors))
    return params


DELAY_QUANTA_PER_S = 100_000  # delays are counted in 10 us quanta before rounding to steps


def _dt_quanta(control_dt: float) -> int:
    quanta = round(control_dt * DELAY_QUANTA_PER_S)
    if quanta < 1 or abs(control_dt * DELAY_QUANTA_PER_S - quanta) > 1e-6:
        raise ValueError(f"control_dt={control_dt} s is not a positive multiple of 10 us")
    return quanta


def delay_steps(seconds, control_dt: float, xp=np):
    """Number of control steps a delay lasts: seconds / control_dt rounded, ties up, as int32.

    The one conversion of the engine (``xp=jax.numpy``, inside jit) and the reference (numpy).
    The delay is taken as float32 (what the device holds) and rounded to whole 10 us quanta by
    one float32 multiply (correctly rounded on every backend, so bit-identical in both); the
    rest is integer arithmetic. Dividing in floats instead gives 5.4999 or 5.5 for 11 ms / 2 ms
    depending on precision, i.e. different step counts on the two paths.
    """
    dt_quanta = _dt_quanta(control_dt)
    quanta = xp.rint(xp.asarray(seconds, dtype=np.float32) * np.float32(DELAY_QUANTA_PER_S)).astype(np.int32)
    return ((quanta + dt_quanta // 2) // dt_quanta).astype(np.int32)


def stack(params_list: list[ControllerParams]) -> ControllerParams:
    """Stack per-trial settings into one ControllerParams with a leading trial axis."""
    return ControllerParams(*[np.asarray([getattr(p, k) for p in params_list], dtype=np.float32) for k in PARAM_NAMES])


def as_arrays(params: ControllerParams, batch: int | None = None) -> ControllerParams:
    """float32 arrays; scalars broadcast to (batch,) when ``batch`` is given."""
    out = []
    for k in PARAM_NAMES:
        v = np.asarray(getattr(params, k), dtype=np.float32)
        if batch is not None:
            v = np.broadcast_to(v, (batch,)).copy()
        out.append(v)
    return ControllerParams(*out)


DEFAULT_PARAMS = ControllerParams()
assert math.isclose(DEFAULT_PARAMS.motor_max_speed, 8.168, rel_tol=1e-3)

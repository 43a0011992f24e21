"""The vectorised FSM and motor profile held to the plain-Python reference; parameter validation."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from segwalk_mjx.control import fsm
from segwalk_mjx.control.motor import ProfileState, profile_step
from segwalk_mjx.control.params import (
    DEFAULT_PARAMS,
    PARAM_NAMES,
    ControllerParams,
    ParameterError,
    delay_steps,
    validate,
)
from segwalk_mjx.control.reference import ReferenceProfile, codes_of, controller_from_codes

DT = 0.002
STEPS = 40


@st.composite
def params_in_range(draw):
    """Random ControllerParams inside the allowed ranges (short delays so they expire in STEPS)."""
    u = lambda lo, hi: draw(st.floats(lo, hi, allow_nan=False))  # noqa: E731
    psi_max = u(0.05, 0.6)
    phi_up = u(-0.9, 0.0)
    phi_up_thres = phi_up - u(0.01, 0.99) * (phi_up + 1.0)
    phi_down = phi_up_thres - u(0.01, 1.0) * (phi_up_thres + 1.0)
    p = ControllerParams(
        psi_max=psi_max,
        psi_thres=psi_max * u(-0.95, 0.95),
        phi_up=phi_up,
        phi_up_thres=phi_up_thres,
        phi_down=max(phi_down, -1.0),
        delta_phi=u(0.0, 1.0),
        t_rise=u(0.0, 0.03),
        t_fall=u(0.0, 0.03),
        motor_max_speed=u(1.0, 12.0),
        motor_max_accel=u(5.0, 500.0),
        contact_threshold=u(0.1, 5.0),
        fall_reach_tol=u(0.0, 0.2),
        head_sync_delay=u(0.0, 0.03),
    )
    p = ControllerParams(*[np.float32(v) for v in p])  # what the JAX side sees exactly
    return validate(p)


@functools.cache
def _vector_rollout(n):
    """jit(scan(fsm_step)) for n segments: compiled once per n."""

    @jax.jit
    def run(state, yaw, roll, contact, params, delays):
        def step(s, x):
            s, t = fsm.fsm_step(s, fsm.Sensors(*x), params, delays)
            return s, (s, t)

        return jax.lax.scan(step, state, (yaw, roll, contact))[1]

    return run


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 6), params=params_in_range(), seed=st.integers(0, 2**31 - 1))
def test_vectorised_fsm_equals_reference(n, params, seed):
    rng = np.random.default_rng(seed)
    yaw_code = rng.integers(0, 8, n)
    yaw_steps = rng.integers(0, 20, n)
    leg_code = rng.integers(0, 4, (n, 2))
    stance = rng.uniform(-1.0, 0.0, (n, 2)).astype(np.float32)
    yaw = rng.uniform(-0.7, 0.7, (STEPS, n)).astype(np.float32)
    roll = rng.uniform(-1.2, 0.1, (STEPS, n, 2)).astype(np.float32)
    contact = rng.random((STEPS, n, 2)) < rng.uniform(0.05, 0.6)

    ref = controller_from_codes(yaw_code, yaw_steps, leg_code, stance, params, DT)
    ref_codes, ref_targets = [], []
    for k in range(STEPS):
        targets = ref.step(yaw[k].astype(float), roll[k].astype(float), contact[k])
        ref_codes.append(codes_of(ref))
        ref_targets.append(targets)

    delays = tuple(jnp.int32(delay_steps(t, DT)) for t in (params.t_rise, params.t_fall, params.head_sync_delay))
    state0 = fsm.FSMState(
        jnp.asarray(yaw_code, jnp.int32),
        jnp.asarray(yaw_steps, jnp.int32),
        jnp.asarray(leg_code, jnp.int32),
        jnp.asarray(stance),
    )
    jparams = ControllerParams(*[jnp.float32(v) for v in params])
    states, targets = _vector_rollout(n)(state0, yaw, roll, contact, jparams, delays)

    np.testing.assert_array_equal(np.asarray(states.yaw_code), [c[0] for c in ref_codes])
    np.testing.assert_array_equal(np.asarray(states.yaw_steps), [c[1] for c in ref_codes])
    np.testing.assert_array_equal(np.asarray(states.leg_code), [c[2] for c in ref_codes])
    assert_close(states.stance_target, [c[3] for c in ref_codes], atol=1e-6, what="stance targets")
    assert_close(targets.yaw, [t[0] for t in ref_targets], atol=1e-6, what="yaw targets")
    assert_close(targets.roll, [t[1] for t in ref_targets], atol=1e-6, what="roll targets")


def test_fsm_sequences_visit_every_state():
    """The random sequences above really exercise the machine (guards against a vacuous test)."""
    rng = np.random.default_rng(0)
    n = 3
    p = ControllerParams(t_rise=0.004, t_fall=0.004, head_sync_delay=0.0)
    ref = controller_from_codes([0, 4, 0], [0, 0, 0], [[0, 0]] * 3, [[-0.8, -0.8]] * 3, p, DT)
    seen_yaw, seen_leg = set(), set()
    for _ in range(400):
        ref.step(rng.uniform(-0.7, 0.7, n), rng.uniform(-1.2, 0.1, (n, 2)), rng.random((n, 2)) < 0.3)
        yc, _, lc, _ = codes_of(ref)
        seen_yaw |= set(yc)
        seen_leg |= {c for row in lc for c in row}
    assert seen_yaw == set(range(8)) and seen_leg == {0, 1, 2, 3}


@settings(max_examples=40, deadline=None)
@given(
    start=st.floats(-1.0, 1.0),
    goals=st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=4),
    v_max=st.floats(0.5, 10.0),
    a_max=st.floats(5.0, 200.0),
)
def test_profile_matches_reference_and_respects_limits(start, goals, v_max, a_max):
    n_per_goal = 150
    ref = ReferenceProfile(start)
    state = ProfileState(jnp.float32(start), jnp.float32(0.0))
    step = jax.jit(profile_step, static_argnums=4)
    ref_pos, ref_vel, jax_pos = [], [], []
    for g in goals:
        for _ in range(n_per_goal):
            ref.step(g, v_max, a_max, DT)
            ref_pos.append(ref.position)
            ref_vel.append(ref.velocity)
            state = step(state, jnp.float32(g), jnp.float32(v_max), jnp.float32(a_max), DT)
            jax_pos.append(float(state.position))
    assert_close(jax_pos, ref_pos, atol=2e-3, what="profile position")
    v = np.array([0.0] + ref_vel)
    assert np.abs(v).max() <= v_max + a_max * DT + 1e-9
    dv = np.abs(np.diff(v))
    assert dv.max() <= 2 * a_max * DT + 1e-9  # velocity continuous (landing stops from < 2 a dt)


@pytest.mark.parametrize("distance", [0.05, 1.5])
def test_profile_is_trapezoidal_or_triangular(distance):
    v_max, a_max = 8.0, 60.0
    ref = ReferenceProfile(0.0)
    vel = []
    for _ in range(1000):
        ref.step(distance, v_max, a_max, DT)
        vel.append(ref.velocity)
    vel = np.array(vel)
    assert ref.position == distance and ref.velocity == 0.0
    if distance < v_max**2 / a_max:  # too short to reach cruise speed: triangular
        assert vel.max() < v_max and vel.max() == pytest.approx(np.sqrt(a_max * distance), rel=0.1)
    else:
        assert vel.max() == pytest.approx(v_max) and (vel == v_max).sum() > 10  # a cruise plateau
    t_move = (vel > 0).sum() * DT
    ideal = distance / v_max + v_max / a_max if distance >= v_max**2 / a_max else 2 * np.sqrt(distance / a_max)
    assert t_move == pytest.approx(ideal, abs=0.02)


def test_defaults_are_valid_and_paper_values():
    validate(DEFAULT_PARAMS)
    assert (DEFAULT_PARAMS.psi_max, DEFAULT_PARAMS.psi_thres, DEFAULT_PARAMS.phi_up) == (0.6, 0.55, -0.1)
    assert (DEFAULT_PARAMS.phi_up_thres, DEFAULT_PARAMS.phi_down, DEFAULT_PARAMS.delta_phi) == (-0.15, -1.0, 0.6)
    assert (DEFAULT_PARAMS.t_rise, DEFAULT_PARAMS.t_fall) == (0.1, 0.1)


@pytest.mark.parametrize(
    "field, value, fragment",
    [
        ("psi_max", 0.7, "psi_max=0.7 outside allowed range (0, 0.6] rad"),
        ("psi_thres", 0.6, "psi_thres=0.6 outside allowed range (-psi_max, psi_max)"),
        ("phi_up", 0.2, "phi_up=0.2 outside allowed range [-1.0, 0]"),
        ("phi_up_thres", -0.05, "phi_up_thres=-0.05 outside allowed range [-1.0, phi_up)"),
        ("phi_down", -1.2, "phi_down=-1.2 outside allowed range [-1.0, phi_up_thres)"),
        ("delta_phi", -0.1, "delta_phi=-0.1 outside allowed range [0, 1.0]"),
        ("t_rise", -0.01, "t_rise=-0.01 outside allowed range [0, 10] s"),
        ("t_fall", float("nan"), "t_fall=nan is not finite"),
        ("motor_max_speed", 0.0, "motor_max_speed=0 outside"),
    ],
)
def test_out_of_range_parameter_is_named(field, value, fragment):
    with pytest.raises(ParameterError, match=None) as err:
        validate(DEFAULT_PARAMS._replace(**{field: value}))
    assert fragment in str(err.value)


def test_float32_values_on_a_closed_bound_are_accepted():
    validate(ControllerParams(*[np.float32(v) for v in DEFAULT_PARAMS]))  # psi_max 0.6 in float32


def test_validation_checks_every_trial_of_a_sweep():
    p = DEFAULT_PARAMS._replace(t_rise=np.array([0.1, 0.2, -1.0]))
    with pytest.raises(ParameterError, match=r"t_rise=-1 \(trial 2\)"):
        validate(p)
    assert set(PARAM_NAMES) >= {
        "psi_max",
        "psi_thres",
        "phi_up",
        "phi_up_thres",
        "phi_down",
        "delta_phi",
        "t_rise",
        "t_fall",
    }

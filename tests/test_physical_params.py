"""Physical parameters per trial: they reach the physics, never recompile, and are validated.

2 segments (3 for the CPU comparison, as in tests/test_model.py) and short rollouts keep the
compiles small. The MJX-vs-CPU check writes the values through the rollout's own
``batch_model`` and compares against CPU MuJoCo models compiled by the builder with the value
baked in (derived constants recomputed by the compiler, which MJX does not do: sim/physical.py).
"""

import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pandas as pd
import pytest

from segwalk_mjx.control.params import PHYSICAL_PARAM_NAMES, ControllerParams, ParameterError, validate
from segwalk_mjx.model import dims
from segwalk_mjx.model.builder import ModelIndex, PhysicsConfig, RobotConfig, build_model
from segwalk_mjx.sim.quiet_mjx import mjx
from segwalk_mjx.sim.rollout import SimConfig, batch_model, batched_axes, trial_keys
from segwalk_mjx.sim.simulator import Simulator
from segwalk_mjx.sweep.config import SweepError, sweep_from_dict
from segwalk_mjx.terrain.generators import TERRAIN_CODES
from tests.helpers import assert_close

# One non-default value per physical parameter, each far enough from the default to show in 0.2 s.
NON_DEFAULT = {
    "foot_friction": 0.5,  # at 0.2 the feet slide and MJX and CPU part by 0.09 even with it compiled in
    "servo_kp": 40.0,
    "servo_kv": 1.0,
    "torque_limit": 1.0,
    "flex_stiffness": 1.2,
    "backbone_stiffness": 2.0,
    "payload_kg": 1.0,
}
# The builder's field for each parameter (flex stiffness pinned: by default it follows servo_kp).
BUILDER_FIELD = {
    "servo_kp": "servo_kp",
    "servo_kv": "servo_kv",
    "torque_limit": "torque_limit",
    "flex_stiffness": "flex_stiffness",
    "backbone_stiffness": "backbone_stiffness",
    "payload_kg": "payload_kg",
}


def _robot(name=None, value=None) -> RobotConfig:
    kw = {"flex_stiffness": dims.DEFAULT_FLEX_STIFFNESS}
    if name == "foot_friction":
        kw["physics"] = PhysicsConfig(friction=value)
    elif name is not None:
        kw[BUILDER_FIELD[name]] = value
    return RobotConfig(3, **kw)


def test_defaults_are_what_the_builder_bakes_in():
    from segwalk_mjx.sim.physical import robot_values

    assert set(NON_DEFAULT) == set(PHYSICAL_PARAM_NAMES)
    baked = robot_values(RobotConfig(3))
    assert baked == {name: getattr(ControllerParams(), name) for name in PHYSICAL_PARAM_NAMES}
    assert baked["torque_limit"] == 7.3 and baked["flex_stiffness"] == dims.derive_flex_stiffness()


def test_batched_values_match_cpu_mujoco_with_the_value_built_in():
    """Open-loop servo setpoints for 0.2 s from one settled state; trial i of one vmapped MJX
    rollout carries case i's value as a batched field, CPU MuJoCo has it compiled in.

    Tolerance as tests/test_model.py (MJX float32 vs CPU float64, qpos within 1e-2). The value
    must also take effect: the CPU rollout moves away from the default one by more than the
    tolerance, and MJX lies at least 2x closer to CPU with the value than to CPU without it.
    The backbone is loaded only when a segment hangs on it, so its case lifts the head's legs.
    """
    walk, lift = 0, 1
    cases = [(None, None, walk), (None, None, lift)]
    cases += [(name, value, lift if name == "backbone_stiffness" else walk) for name, value in NON_DEFAULT.items()]
    base = build_model(_robot())
    idx = ModelIndex.from_model(base, 3)
    d = mujoco.MjData(base)
    d.qpos[idx.roll_qpos] = -0.8
    d.ctrl[idx.roll_act.ravel()] = -0.8
    d.qpos[2] = 0.15
    mujoco.mj_step(base, d, 150)  # settle on flat ground (default model)
    n_steps = 100
    t = np.arange(n_steps) * base.opt.timestep
    ctrl = np.zeros((2, n_steps, base.nu))
    ctrl[:, :, idx.yaw_act] = 0.4 * np.sin(2 * np.pi * 1.5 * t)[:, None]
    ctrl[:, :, idx.roll_act.ravel()] = -0.8 + 0.2 * np.sin(2 * np.pi * 1.5 * t)[:, None]
    ctrl[lift, :, idx.roll_act[0]] = 0.3  # the head lifts its legs and hangs on the backbone joint

    q_cpu = []
    for name, value, program in cases:
        m = build_model(_robot(name, value))
        dc = mujoco.MjData(m)
        dc.qpos[:], dc.qvel[:] = d.qpos, d.qvel
        rows = []
        for u in ctrl[program]:
            dc.ctrl[:] = u
            mujoco.mj_step(m, dc)
            rows.append(dc.qpos.copy())
        q_cpu.append(np.array(rows))
    q_cpu = np.array(q_cpu)

    b = len(cases)
    values = {n: np.full(b, getattr(ControllerParams(), n), np.float32) for n in ControllerParams._fields}
    for i, (name, value, _) in enumerate(cases):
        if name is not None:
            values[name][i] = value
    params = ControllerParams(**values)
    cfg = SimConfig(robot=_robot(), per_trial_physics=True)
    mx = mjx.put_model(base)
    grid = cfg.robot.grid
    flat = jnp.full(b, TERRAIN_CODES["flat"], jnp.int32)
    batched = batch_model(mx, cfg, jnp.zeros((b, grid.nrow, grid.ncol)), flat, params)
    dx = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (b, *x.shape)), mjx.put_data(base, d))
    programs = jnp.asarray(ctrl[[program for _, _, program in cases]], jnp.float32)

    @jax.jit
    def run(batched, dx, ctrl):
        def one(m, dx, ctrl):
            def step(dx, u):
                dx = mjx.step(m, dx.replace(ctrl=u))
                return dx, dx.qpos

            return jax.lax.scan(step, dx, ctrl)[1]

        return jax.vmap(one, in_axes=(batched_axes(mx, True), 0, 0))(batched, dx, ctrl)

    q_mjx = np.asarray(run(batched, dx, programs))
    for i, (name, value, program) in enumerate(cases):
        what = f"{name or 'default'}={value}"
        assert_close(q_mjx[i], q_cpu[i], atol=1e-2, what=f"qpos MJX vs CPU, {what}")
        if name is not None:
            effect = np.max(np.abs(q_cpu[i] - q_cpu[program]))
            assert effect > 1e-2, f"{what} changes the CPU rollout by only {effect:.3g}"
            to_value, to_default = np.max(np.abs(q_mjx[i] - q_cpu[i])), np.max(np.abs(q_mjx[i] - q_cpu[program]))
            assert 2 * to_value < to_default, f"{what}: MJX {to_value:.3g} from CPU with it, {to_default:.3g} without"


@pytest.mark.slow
def test_sweeping_every_physical_parameter_compiles_once():
    """Two batches, each trial with other values of every physical parameter: one compile, and
    the values change the walking."""
    sim = Simulator(SimConfig(robot=RobotConfig(2), duration=0.4, obs_every=10, per_trial_physics=True))
    keys = trial_keys(0, np.arange(2))
    codes = np.full(2, TERRAIN_CODES["flat"], np.int32)
    default = ControllerParams()
    other = default._replace(**NON_DEFAULT)
    low = ControllerParams(*[np.array([a, b], np.float32) for a, b in zip(default, other, strict=True)])
    mid = {n: (getattr(default, n) + v) / 2 for n, v in NON_DEFAULT.items()}
    high = low._replace(**{n: np.array([mid[n], v], np.float32) for n, v in NON_DEFAULT.items()})
    first = sim.rollout(keys, low, codes)
    second = sim.rollout(keys, high, codes)
    assert sim.compile_count() == 1
    assert not np.array_equal(first["seg_pos"][0], second["seg_pos"][0])  # trial 0: default -> mid values
    assert not np.array_equal(first["seg_pos"][0], first["seg_pos"][1])


def test_physical_values_need_per_trial_physics():
    sim = Simulator(SimConfig(robot=RobotConfig(2), duration=0.1, obs_every=10))
    with pytest.raises(ValueError, match=r"servo_kp=40 differs from the robot's 20.*per_trial_physics"):
        sim.launch(trial_keys(0, np.arange(1)), ControllerParams(servo_kp=40.0), np.full(1, TERRAIN_CODES["flat"]))
    assert sim.compile_count() == 0


@pytest.mark.parametrize(
    ("name", "bad", "allowed"),
    [
        ("foot_friction", -0.1, "[0, 5]"),
        ("servo_kp", 0.0, "(0, 200] N m/rad"),
        ("servo_kv", 3.0, "[0, 2] N m s/rad"),
        ("torque_limit", 20.0, "(0, 15] N m"),
        ("flex_stiffness", 0.05, "[0.1, 20] N m/rad"),
        ("backbone_stiffness", 500.0, "[0, 200] N m/rad"),
        ("payload_kg", -1.0, "[0, 10] kg"),
    ],
)
def test_out_of_range_values_name_the_field_and_range(name, bad, allowed):
    with pytest.raises(ParameterError) as err:
        validate(ControllerParams(**{name: bad}))
    assert name in str(err.value) and allowed in str(err.value)
    with pytest.raises(SweepError) as err:
        sweep_from_dict({"params": {name: [getattr(ControllerParams(), name), bad]}})
    assert f"params.{name}" in str(err.value) and allowed in str(err.value)


def test_sweep_turns_per_trial_physics_on_only_when_a_value_leaves_its_default():
    plain = sweep_from_dict({"physics": {"friction": 1.5}})
    assert not plain.per_trial_physics and not plain.sim_config(3).per_trial_physics
    assert set(plain.trial_params([0])["foot_friction"]) == {1.5}  # follows physics.friction
    assert plain.hash == sweep_from_dict({"physics": {"friction": 1.5}, "params": {"foot_friction": 1.5}}).hash
    assert sweep_from_dict({"params": {"payload_kg": [0.0, 0.5]}}).sim_config(3).per_trial_physics
    assert sweep_from_dict({"terrain": {"kinds": ["hill"], "params": {"hill": {"servo_kp": 30.0}}}}).per_trial_physics
    assert sweep_from_dict({"params": {"servo_kv": 0.2}}).hash != sweep_from_dict({}).hash


SWEEP = """
[sweep]
name = "physical"
trials = 1
duration_s = 1.0
[robot]
segments = 2
[sim]
obs_every = 20
[params]
servo_kp = [20.0, 30.0]
foot_friction = 0.8
servo_kv = 0.1
torque_limit = 6.0
flex_stiffness = 3.0
backbone_stiffness = 10.0
payload_kg = 0.2
[metrics]
calibration_trials = 1
transient_s = 0.2
"""


@pytest.mark.slow
def test_trials_table_has_the_physical_parameters_by_name(tmp_path):
    (tmp_path / "sweep.toml").write_text(SWEEP)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "segwalk_mjx.cli", "run", tmp_path / "sweep.toml", "--out", out, "--no-progress"]
    res = subprocess.run(list(map(str, cmd)), capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    table = pd.read_parquet(out / "trials.parquet").sort_values("trial_id")
    assert list(table["servo_kp"]) == [20.0, 30.0]
    expected = {"foot_friction": 0.8, "servo_kv": 0.1, "torque_limit": 6.0, "flex_stiffness": 3.0}
    expected.update(backbone_stiffness=10.0, payload_kg=0.2)
    for name, value in expected.items():
        np.testing.assert_allclose(table[name], value, rtol=1e-6, err_msg=name)

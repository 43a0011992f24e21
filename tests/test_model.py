"""Robot model: structure, masses, the leg-stiffness design criterion, MJCF files, MJX vs CPU."""

import math
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from helpers import assert_close
from mujoco import mjx

from segwalk_mjx.model import dims
from segwalk_mjx.model.builder import ModelIndex, PhysicsConfig, RobotConfig, build_model, model_xml
from segwalk_mjx.terrain import generators as terrain

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("n", [2, 3, 5, 8])
def test_model_compiles_for_n_segments(n):
    m = build_model(RobotConfig(n))
    # 7 joints with 1 dof per segment (yaw, 2 x (roll + 2 flex)), n - 1 backbone pitch joints, a free root.
    assert m.nv == 6 + 7 * n + (n - 1)
    assert m.nu == 3 * n and m.nsensor == 2 * n
    assert math.isclose(m.body_mass.sum(), n * dims.SEGMENT_MASS, rel_tol=1e-9)
    mx = mjx.put_model(m)  # MJX accepts it (hfield, sensors, actuators supported)
    assert mx.nv == m.nv
    d = mujoco.MjData(m)
    mujoco.mj_step(m, d, 10)
    assert np.isfinite(d.qpos).all()


def test_feet_and_body_spheres_collide_with_terrain_only():
    m = build_model(RobotConfig(3))
    idx = ModelIndex.from_model(m, 3)
    terrain_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
    colliding = {g for g in range(m.ngeom) if m.geom_contype[g] or m.geom_conaffinity[g]}
    belly = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"seg{i}_{s}_belly") for i in range(3) for s in "LR"}
    assert colliding == set(idx.foot_geom.ravel()) | belly | {terrain_geom}
    robot = sorted(colliding - {terrain_geom})
    # Spheres only (box-heightfield contact is ~18x dearer), and they never collide with each other.
    assert (m.geom_type[robot] == mujoco.mjtGeom.mjGEOM_SPHERE).all() and (m.geom_contype[robot] == 0).all()
    assert m.geom_contype[terrain_geom] == 1 and m.geom_conaffinity[terrain_geom] == 0
    no_body = build_model(RobotConfig(3, body_contact=False))
    assert no_body.ngeom == m.ngeom - len(belly)


@pytest.mark.parametrize("friction", [0.5, 1.5])
def test_physics_friction_is_the_contact_friction(friction):
    """MuJoCo (and MJX) take the larger of two geoms' coefficients, so the terrain must carry the
    same value as the feet: before, the terrain's default 1.0 silently overrode anything lower."""
    cfg = RobotConfig(3, physics=PhysicsConfig(friction=friction))
    m = build_model(cfg)
    d = mujoco.MjData(m)
    d.qpos[2] = 0.12
    mujoco.mj_step(m, d, 200)  # settle onto flat ground
    assert d.ncon > 0
    np.testing.assert_allclose(d.contact.friction[: d.ncon, 0], friction)
    dx = mjx.forward(mjx.put_model(m), mjx.put_data(m, d))
    contact = getattr(dx, "_impl", dx).contact  # MJX 3.3+ keeps contacts in the backend's part
    active = np.asarray(contact.dist) < 0
    assert active.any()
    np.testing.assert_allclose(np.asarray(contact.friction)[active, 0], friction, rtol=1e-6)


def test_fallen_body_rests_on_the_ground():
    """With the legs folded up the body lands on its spheres instead of sinking into the terrain."""
    m = build_model(RobotConfig(3))
    d = mujoco.MjData(m)
    idx = ModelIndex.from_model(m, 3)
    d.qpos[idx.roll_qpos] = 0.3  # feet up, above the body's underside
    d.ctrl[idx.roll_act.ravel()] = 0.3
    d.qpos[2] = 0.1
    mujoco.mj_step(m, d, int(2.0 / m.opt.timestep))
    underside = d.xpos[idx.seg_body][:, 2] + dims.ROLL_MOTOR_UNDERSIDE
    assert underside.min() > -0.005, f"body sank {-underside.min():.3f} m into the ground"


def test_leg_length_gives_the_paper_foot_clearance():
    """Line 298: the 0.04 m riser is half the foot clearance; the committed L solves for it."""
    assert dims.derive_leg_length() == pytest.approx(dims.LEG_LENGTH, abs=5e-4)
    assert dims.swing_clearance() == pytest.approx(dims.FOOT_CLEARANCE, abs=2e-3)


def test_swing_clearance_in_simulation():
    """A tripod standing at the operating roll lifts its other legs to phi_up: the feet clear the
    ground by about twice the stair riser (line 298), as the statics of ``swing_clearance`` say."""
    m = build_model(RobotConfig(3))
    d = mujoco.MjData(m)
    idx = ModelIndex.from_model(m, 3)
    stance = {(0, 0), (1, 1), (2, 0)}
    for i in range(3):
        for j in range(2):
            roll = dims.OPERATING_STANCE_ROLL if (i, j) in stance else dims.TABLE1_PHI_UP
            d.qpos[idx.roll_qpos[i, j]] = roll
            d.ctrl[idx.roll_act[i, j]] = roll
    d.qpos[2] = dims.unloaded_height(dims.OPERATING_STANCE_ROLL) + 0.002
    mujoco.mj_step(m, d, int(2.0 / m.opt.timestep))
    lifted = [idx.foot_geom[i, 1 - j] for i, j in sorted(stance)]
    clearance = d.geom_xpos[lifted][:, 2] - dims.FOOT_RADIUS
    assert clearance.min() == pytest.approx(dims.FOOT_CLEARANCE, abs=0.012), clearance


def test_stance_margin_on_the_design_slope():
    """Line 296: on the 13.3 degree hill the COM stays within the support polygon.

    Worst case over a whole stance (yaw -psi_max..psi_max), both tripods, uphill and downhill,
    rigid legs at the operating stance roll. The hexapod's margin is thin (about 1.2 cm); longer
    robots stand on many more feet.
    """
    from segwalk_mjx.model.stability import stance_margin

    hexapod = stance_margin(RobotConfig(3))
    assert hexapod["margin_m"] >= 0.01, hexapod
    assert hexapod["flat_margin_m"] > hexapod["margin_m"]
    assert 0.10 < hexapod["com_height_m"] < 0.15
    assert abs(hexapod["yaw_at_worst_rad"]) == pytest.approx(0.6)  # the stroke's ends are worst
    assert stance_margin(RobotConfig(8))["margin_m"] > 3 * hexapod["margin_m"]
    # A steeper slope than the paper's tips it: the check can fail.
    assert stance_margin(RobotConfig(3), slope_deg=25.0)["margin_m"] < 0


def test_bad_segment_count_is_rejected():
    with pytest.raises(ValueError, match="n_segments"):
        RobotConfig(1)


def test_leg_stiffness_gives_design_sag():
    """Standing on a tripod at roll 45 degrees, the body sinks 10% +- 2% of its unloaded height.

    Frictionless feet and a stiff backbone realise the derivation's assumptions (vertical
    reactions, rigid body); the time step is reduced so that the stiff backbone stays stable.
    """
    cfg = RobotConfig(3, physics=PhysicsConfig(timestep=0.0005, foot_condim=1), backbone_stiffness=2000.0)
    m = build_model(cfg)
    d = mujoco.MjData(m)
    idx = ModelIndex.from_model(m, 3)
    stance = {(0, 0), (1, 1), (2, 0)}  # front-left, middle-right, rear-left
    for i in range(3):
        for j in range(2):
            roll = dims.DESIGN_ROLL if (i, j) in stance else -0.1
            d.qpos[idx.roll_qpos[i, j]] = roll
            d.ctrl[idx.roll_act[i, j]] = roll
    h0 = dims.unloaded_height()
    d.qpos[2] = h0 + 0.001
    mujoco.mj_step(m, d, int(3.0 / m.opt.timestep))
    touch = d.sensordata[idx.touch_adr]
    assert all(touch[i, j] > 1.0 for i, j in stance) and touch.sum() == pytest.approx(
        3 * dims.SEGMENT_MASS * dims.GRAVITY, rel=0.02
    )
    sag = (h0 - d.xpos[idx.seg_body][:, 2].mean()) / h0
    assert 0.08 <= sag <= 0.12, f"sag {sag:.3f} of unloaded height"


def test_derived_stiffness_matches_linear_theory_for_small_loads():
    # For small loads the exact statics reduce to c = cos^2 (5 l^2 / k + 9 l^2 / kp).
    k, kp, f = 5.0, 20.0, 1e-3
    lp, c2 = dims.LEG_PIECE_LENGTH, 0.5
    assert dims.leg_sag(f, k, kp) / f == pytest.approx(c2 * (5 * lp**2 / k + 9 * lp**2 / kp), rel=1e-3)


@pytest.mark.parametrize("n", [3, 8])
def test_committed_mjcf_matches_builder(n):
    path = ROOT / "models" / f"segwalk_{n}seg.xml"
    assert path.read_text() == model_xml(RobotConfig(n)), (
        f"{path} drifted: run `segwalk model --segments {n} --out {path}`"
    )
    m = mujoco.MjModel.from_xml_path(str(path))
    assert m.nu == 3 * n


@pytest.mark.parametrize("ground", ["flat", "rough"])
def test_mjx_matches_cpu_mujoco_short_rollout(ground):
    """Same model, state and open-loop servo setpoints: MJX (float32) tracks CPU MuJoCo (float64).

    Tolerance: 0.2 s of walking-like motion with feet in contact; every qpos entry (rad or m)
    within 1e-2 (measured: 4e-3 flat, 5e-3 rough): float32 round-off amplified by contact events
    (MJX keeps 4 contacts per foot on a heightfield, CPU MuJoCo finds its own set).
    """
    cfg = RobotConfig(3)
    m = build_model(cfg)
    heights = terrain.terrain_heights(jax.random.key(4), terrain.TERRAIN_CODES[ground], cfg.grid)
    m.hfield_data[:] = np.asarray(terrain.to_hfield_data(heights, cfg.grid))
    d = mujoco.MjData(m)
    idx = ModelIndex.from_model(m, 3)
    d.qpos[idx.roll_qpos] = -0.8
    d.ctrl[idx.roll_act.ravel()] = -0.8
    d.qpos[2] = float(np.asarray(heights).max()) + 0.15
    mujoco.mj_step(m, d, 150)  # settle onto the terrain on CPU first
    n_steps = 100
    t = np.arange(n_steps) * m.opt.timestep
    ctrl = np.zeros((n_steps, m.nu))
    ctrl[:, idx.yaw_act] = 0.4 * np.sin(2 * np.pi * 1.5 * t)[:, None]
    ctrl[:, idx.roll_act.ravel()] = -0.8 + 0.2 * np.sin(2 * np.pi * 1.5 * t)[:, None]
    mx = mjx.put_model(m)
    dx = mjx.put_data(m, d)

    @jax.jit
    def run(dx, ctrl):
        def step(dx, u):
            dx = mjx.step(mx, dx.replace(ctrl=u))
            return dx, dx.qpos

        return jax.lax.scan(step, dx, ctrl)[1]

    q_mjx = np.asarray(run(dx, jnp.asarray(ctrl, jnp.float32)))
    q_cpu = []
    for u in ctrl:
        d.ctrl[:] = u
        mujoco.mj_step(m, d)
        q_cpu.append(d.qpos.copy())
    q_cpu = np.array(q_cpu)
    assert np.ptp(q_cpu[:, idx.yaw_qpos]) > 0.3  # the rollout really moves
    assert d.ncon > 0  # ... with feet on the ground
    assert_close(q_mjx, q_cpu, atol=1e-2, what="qpos MJX vs CPU")

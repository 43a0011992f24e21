"""Per-trial physical parameters written into model fields: one code path for MJX and CPU MuJoCo.

``physical_fields`` maps the physical ``ControllerParams`` fields of one trial (friction, servo
gains, torque limit, hinge and backbone stiffness, payload) onto the model arrays that carry
them. Written with ``xp.where`` over constant masks, it runs on ``jax.numpy`` inside the rollout
(where the arrays become batched ``mjx.Model`` fields: sim/rollout.py ``batched_axes``) and on
numpy for ``CpuReferenceRunner``, so both simulate the same robot.

Derived constants: MuJoCo's compiler (``mj_setConst``) computes ``body_invweight0``,
``dof_invweight0`` and ``stat.meaninertia`` from the masses at qpos0; MJX has no set_const, so
these keep the payload-free values. In the MJX step they only scale the constraint regulariser
(diagApprox of contact and joint-limit rows) and the solver's tolerance; the masses that enter
the dynamics (``body_mass``, ``body_inertia``) are exact. ``body_subtreemass`` is used only by
subtree sensors, which this model has none of. tests/test_physical_params.py bounds the effect
against CPU MuJoCo compiled with the payload.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from segwalk_mjx.model import dims

# Model arrays that the physical parameters write (each gets a trial axis in the rollout).
FIELDS = (
    "geom_friction",
    "actuator_gainprm",
    "actuator_biasprm",
    "actuator_forcerange",
    "jnt_stiffness",
    "body_mass",
    "body_inertia",
)


@dataclasses.dataclass(frozen=True)
class PhysicalIndex:
    """Constant masks of the entries each physical parameter writes, all numpy bool."""

    contact_geom: np.ndarray  # (ngeom,) geoms that collide: terrain, feet, body spheres
    flex_joint: np.ndarray  # (njnt,) compliant leg hinges
    backbone_joint: np.ndarray  # (njnt,) passive backbone pitch joints
    payload_body: np.ndarray  # (nbody,) backbone bodies seg0..seg{N-1}
    n_segments: int

    @classmethod
    def from_model(cls, m: mujoco.MjModel, n_segments: int) -> PhysicalIndex:
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or "" for j in range(m.njnt)]
        bodies = {f"seg{i}" for i in range(n_segments)}
        return cls(
            contact_geom=(m.geom_contype != 0) | (m.geom_conaffinity != 0),
            flex_joint=np.array(["_flex" in nm for nm in names]),
            backbone_joint=np.array([nm.startswith("backbone") for nm in names]),
            payload_body=np.array(
                [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) in bodies for b in range(m.nbody)]
            ),
            n_segments=n_segments,
        )


def check_base_robot(robot) -> None:
    """The per-trial payload adds to the base model's masses: the base must carry none."""
    if robot.payload_kg != 0:
        raise ValueError(
            f"robot.payload_kg={robot.payload_kg}: the batched rollout and the CPU reference take the "
            "payload per trial (ControllerParams.payload_kg); build the robot without one"
        )


def robot_values(robot) -> dict[str, float]:
    """The physical parameter values that ``build_model(robot)`` bakes in, keyed by field name."""
    return {
        "foot_friction": robot.physics.friction,
        "servo_kp": robot.servo_kp,
        "servo_kv": robot.servo_kv,
        "torque_limit": robot.torque_limit,
        "flex_stiffness": robot.leg_stiffness,
        "backbone_stiffness": robot.backbone_stiffness,
        "payload_kg": robot.payload_kg,
    }


def check_params_match_robot(params, robot) -> None:
    """Without per-trial physics the model's own values hold: refuse trials asking for others.

    ``params``: ControllerParams, fields scalar or (B,); compared in float32 (what the device holds).
    """
    for name, value in robot_values(robot).items():
        given = np.asarray(getattr(params, name), np.float32)
        if np.any(given != np.float32(value)):
            first = np.atleast_1d(given)[np.flatnonzero(np.atleast_1d(given != np.float32(value)))[0]]
            raise ValueError(
                f"{name}={first:g} differs from the robot's {value:g}, but SimConfig.per_trial_physics is off: "
                "turn it on to set physical parameters per trial"
            )


def physical_fields(base: dict, params, index: PhysicalIndex, xp=np) -> dict:
    """New values of ``FIELDS`` for one trial.

    Args:
        base: the payload-free model's arrays, keyed by ``FIELDS`` name (numpy or jax).
        params: ControllerParams of one trial (its physical fields scalars).
        index: masks of the model (``PhysicalIndex.from_model``).
        xp: numpy or jax.numpy.
    Returns:
        dict of arrays of the shapes of ``base``.
    """
    f32 = base["geom_friction"].dtype

    def col(n_cols, k):  # (1, n_cols) mask of column k
        return (np.arange(n_cols) == k)[None, :]

    friction = base["geom_friction"]
    friction = xp.where(index.contact_geom[:, None] & col(3, 0), xp.asarray(params.foot_friction, f32), friction)
    kp = xp.asarray(params.servo_kp, f32)
    kv = xp.asarray(params.servo_kv, f32)
    gain = xp.where(col(10, 0), kp, base["actuator_gainprm"])
    bias = xp.where(col(10, 1), -kp, xp.where(col(10, 2), -kv, base["actuator_biasprm"]))
    tau = xp.asarray(params.torque_limit, f32)
    forcerange = xp.broadcast_to(xp.stack([-tau, tau]), base["actuator_forcerange"].shape).astype(f32)
    stiffness = xp.where(
        index.flex_joint,
        xp.asarray(params.flex_stiffness, f32),
        xp.where(index.backbone_joint, xp.asarray(params.backbone_stiffness, f32), base["jnt_stiffness"]),
    )
    # A ball of m = payload / N at each backbone body's centre of mass: the mass adds, and each
    # principal inertia gains the ball's own 2/5 m r^2 (axes unchanged).
    ball = xp.asarray(params.payload_kg, f32) / np.float32(index.n_segments)
    mass = base["body_mass"] + xp.where(index.payload_body, ball, np.float32(0))
    ball_inertia = np.float32(0.4 * dims.PAYLOAD_RADIUS**2) * ball
    inertia = base["body_inertia"] + xp.where(index.payload_body[:, None], ball_inertia, np.float32(0))
    return {
        "geom_friction": friction,
        "actuator_gainprm": gain,
        "actuator_biasprm": bias,
        "actuator_forcerange": forcerange,
        "jnt_stiffness": stiffness,
        "body_mass": mass,
        "body_inertia": inertia,
    }


def write_cpu_model(m: mujoco.MjModel, base: dict, params, index: PhysicalIndex):
    """Write one trial's physical parameters into CPU model ``m`` in place (``base``: its
    payload-free arrays, copied at construction). Derived constants stay as compiled, as in MJX."""
    for name, value in physical_fields(base, params, index, np).items():
        getattr(m, name)[:] = value

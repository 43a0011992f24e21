"""The batched simulation core: controller + motor profile + MJX physics, one compiled rollout.

The core is a pure function, the way ``mjx.step(m, d)`` is: :func:`rollout` of (static
``SimConfig``, per-trial batched model, parameters, trial keys, terrain codes, heights); the
helpers :func:`terrain_batch` and :func:`batch_model` make its inputs and :func:`simulate`
chains the three. ``sim/simulator.py``'s :class:`Simulator` is a thin wrapper that
compiles them once per robot shape, runs CPU sub-batches and time blocks and returns numpy arrays.

Layout: ``jit(scan over samples(scan over steps(vmap over trials(step))))``. The trial axis is
inside the time loop because on CPU the other nesting is pathologically slow (NOTES 3); on GPU
both run alike. Per trial the model differs only in batched array fields (terrain heights,
gravity, and the physical parameters of sim/physical.py: friction, servo gains, torque limit,
stiffnesses, payload), so one compile serves every terrain and every parameter value. On CPU a batch runs as
sub-batches of ``batch_block`` trials through one program compiled for that size
(``auto_batch_block``); on GPU the whole batch is one program.

Randomness: ``trial_key = fold_in(root_key, trial_id)``; streams of a trial key: 0 terrain,
1 initial phases, 2 initial pose. With ``batch_block`` > 0 (CPU) a trial's result is bit-identical
whatever batch it runs in; with 0 (GPU) it may differ in the last bits (README, "Reproducibility").

Divergence: after every physics step a trial whose qpos/qvel is not finite or whose speed exceeds
``SimConfig.max_speed`` is frozen at its last good state and flagged; the batch goes on.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from segwalk_mjx.control import fsm
from segwalk_mjx.control.initial import sample_initial_phases
from segwalk_mjx.control.motor import ProfileState, profile_step
from segwalk_mjx.control.params import ControllerParams, delay_steps
from segwalk_mjx.model import dims
from segwalk_mjx.model.builder import ModelIndex, RobotConfig, build_model
from segwalk_mjx.sim import physical
from segwalk_mjx.sim.config import SimConfig  # its old home: importable from here too
from segwalk_mjx.sim.quiet_mjx import mjx
from segwalk_mjx.terrain import generators as terrain

STREAM_TERRAIN, STREAM_PHASE, STREAM_POSE = 0, 1, 2
CPU_BATCH_BLOCK = 8  # trials per vmapped sub-batch on CPU (see auto_batch_block)
# jaxlib 0.10-0.11 splits a batched CPU LAPACK call over the intra-op thread pool once batch x
# flops reaches this, and the calling pool thread then blocks until the pieces are done.
LAPACK_PARALLEL_WORK = 200_000


def auto_batch_block(platform: str, nv: int) -> int:
    """Trials per vmapped sub-batch of a rollout on ``platform``; 0: the whole batch at once.

    CPU: every trial is computed by one compiled program of a fixed batch size, so its result
    does not depend on the chunk size (XLA:CPU compiles some ops differently at other batch
    sizes), and that size keeps every batched Cholesky (nv x nv, ~nv^3/3 flops) below
    ``LAPACK_PARALLEL_WORK``: two such calls split over a two-thread pool wait for pieces that
    no free thread can run, and the rollout hangs (README, "Reproducibility").
    """
    if platform != "cpu":
        return 0
    return int(min(CPU_BATCH_BLOCK, max(1, (LAPACK_PARALLEL_WORK - 1) // max(1, nv**3 // 3))))


class TrialState(NamedTuple):
    data: mjx.Data
    ctrl: fsm.FSMState
    profile: ProfileState  # (N, 3) setpoints in actuator order yaw, roll L, roll R
    diverged: jax.Array  # () bool
    diverged_step: jax.Array  # () int32, physics step of divergence, -1 if none
    contact_cap_hit: jax.Array  # () bool, physics.contact_cap may have dropped a touching contact


class Observation(NamedTuple):
    """One sample of one trial (a rollout returns these with leading axes (B, T))."""

    seg_pos: jax.Array  # (N, 3) m, world position of each segment frame
    seg_zaxis: jax.Array  # (N, 3) unit, segment local z axis in world
    foot_pos: jax.Array  # (N, 2, 3) m, world foot centre positions
    yaw: jax.Array  # (N,) rad
    roll: jax.Array  # (N, 2) rad
    contact: jax.Array  # (N, 2) bool
    yaw_code: jax.Array  # (N,) int8
    leg_code: jax.Array  # (N, 2) int8
    ground_z: jax.Array  # () m, mean terrain height under the N segments
    diverged: jax.Array  # () bool
    qpos: jax.Array | None = None  # (nq,) only with SimConfig.record_qpos


@functools.cache
def _robot_statics(robot: RobotConfig) -> tuple[ModelIndex, mjx.Data]:
    """Addresses into the model of ``robot`` and its initial (qpos0, zero velocity) MJX data:
    derived from the static config alone, once per robot."""
    mj_model = build_model(robot)
    with jax.ensure_compile_time_eval():  # concrete arrays even when first called inside a trace
        data0 = mjx.make_data(mjx.put_model(mj_model))
    return ModelIndex.from_model(mj_model, robot.n_segments), data0


@functools.cache
def _physical_index(robot: RobotConfig) -> physical.PhysicalIndex:
    return physical.PhysicalIndex.from_model(build_model(robot), robot.n_segments)


BATCHED_FIELDS = ("hfield_data", "opt.gravity", *physical.FIELDS)


def batched_axes(model: mjx.Model, per_trial_physics: bool = False):
    """vmap axes of a per-trial batch of ``model``: 0 for the fields trials differ in (terrain
    heights ``hfield_data``, ``opt.gravity``, and with ``per_trial_physics`` the physical fields
    ``physical.FIELDS``), None for every shared field."""
    fields = BATCHED_FIELDS if per_trial_physics else BATCHED_FIELDS[:2]
    return jax.tree_util.tree_map(lambda _: None, model).tree_replace(dict.fromkeys(fields, 0))


TERRAIN_SHAPE_FIELDS = ("rough_z_scale", "rough_corr_length", "hill_slope_deg", "stair_riser")


def terrain_batch(grid, trial_keys, terrain_codes, params: ControllerParams) -> jax.Array:
    """Per-trial terrain heights (m), shape (B, nrow, ncol), drawn from each trial's key.

    ``trial_keys``: (B,) typed keys; ``terrain_codes``: (B,) int (``terrain.TERRAIN_CODES``);
    ``params``: the trials' ControllerParams (scalar or (B,) fields); its terrain fields
    (``TERRAIN_SHAPE_FIELDS``: rough height and correlation length, hill slope, stair riser)
    shape each trial's terrain.
    """
    keys = jax.vmap(lambda k: jax.random.fold_in(k, STREAM_TERRAIN))(trial_keys)
    codes = jnp.asarray(terrain_codes)
    shape = [jnp.broadcast_to(jnp.asarray(getattr(params, f), jnp.float32), codes.shape) for f in TERRAIN_SHAPE_FIELDS]
    return jax.vmap(lambda k, c, *s: terrain.terrain_heights(k, c, grid, *s))(keys, codes, *shape)


def batch_model(model: mjx.Model, cfg: SimConfig, heights, terrain_codes, params: ControllerParams) -> mjx.Model:
    """``model`` (of ``cfg.robot``) with a leading trial axis on the fields of ``batched_axes``.

    ``heights``: (B, nrow, ncol) m on ``cfg.robot.grid``; ``terrain_codes``: (B,) int, floating
    trials get zero gravity; ``params``: ControllerParams with fields (B,), whose physical fields
    are written per trial (``physical.physical_fields``) when ``cfg.per_trial_physics``.
    """
    hfield = jax.vmap(lambda h: terrain.to_hfield_data(h, cfg.robot.grid))(heights)
    gz = jnp.where(terrain_codes == terrain.FLOATING, 0.0, -dims.GRAVITY)
    gravity = jnp.stack([jnp.zeros_like(gz), jnp.zeros_like(gz), gz], axis=-1)
    index = _physical_index(cfg.robot)
    base = {name: getattr(model, name) for name in physical.FIELDS}

    def one(h, g, p):
        fields = physical.physical_fields(base, p, index, jnp) if cfg.per_trial_physics else {}
        return model.tree_replace({"hfield_data": h, "opt.gravity": g, **fields})

    return jax.vmap(one, out_axes=batched_axes(model, cfg.per_trial_physics))(hfield, gravity, params)


def delays_in_steps(params: ControllerParams, control_dt: float) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(rise, fall, head) delays of one trial in control steps, int32 (``delay_steps``)."""
    return tuple(delay_steps(t, control_dt, jnp) for t in (params.t_rise, params.t_fall, params.head_sync_delay))


def initial_states(
    cfg: SimConfig, batched_model: mjx.Model, params: ControllerParams, trial_keys, terrain_codes, heights
):
    """Initial ``TrialState`` batch: random phases and heading from each key, dropped onto its terrain.

    Arguments as :func:`rollout` (fields of ``params`` shape (B,)).
    """
    one = functools.partial(_initial_state, cfg)
    return jax.vmap(one, in_axes=(batched_axes(batched_model, cfg.per_trial_physics), 0, 0, 0, 0))(
        batched_model, trial_keys, params, heights, terrain_codes
    )


def start(
    cfg: SimConfig, batched_model: mjx.Model, params: ControllerParams, trial_keys, terrain_codes, heights, nan_mask
) -> TrialState:
    """The ``TrialState`` batch a rollout starts from (arguments as :func:`rollout`)."""
    st = initial_states(cfg, batched_model, params, trial_keys, terrain_codes, heights)
    nan_vel = jnp.where(nan_mask[:, None], jnp.nan, st.data.qvel)
    return st._replace(data=st.data.replace(qvel=nan_vel))


def advance(
    cfg: SimConfig, batched_model: mjx.Model, params: ControllerParams, heights, st: TrialState, first_sample, n_samples
) -> tuple[Observation, TrialState]:
    """Simulate ``n_samples`` (static) observation samples from ``st``, the first being sample
    number ``first_sample`` (traced int32; it numbers the divergence steps) of the trial.

    Returns (observations with leading axes (B, n_samples), TrialState after them). Chained
    from :func:`start`, blocks of any length give the steps of one :func:`rollout`.
    """
    axes = batched_axes(batched_model, cfg.per_trial_physics)
    delays = jax.vmap(lambda p: delays_in_steps(p, cfg.control_dt))(params)
    step_b = jax.vmap(functools.partial(_control_and_step, cfg), in_axes=(axes, 0, 0, 0, None))
    observe_b = jax.vmap(functools.partial(_observe, cfg))
    n_ctrl = cfg.obs_every // cfg.control_decimation

    def sample(st, sample_index):
        def one(st, j):
            step_index = (sample_index * n_ctrl + j) * cfg.control_decimation
            return step_b(batched_model, st, params, delays, step_index), None

        st, _ = jax.lax.scan(one, st, jnp.arange(n_ctrl))
        return st, observe_b(st, heights)

    st, obs = jax.lax.scan(sample, st, first_sample + jnp.arange(n_samples))
    obs = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), obs)
    return obs, st


def rollout(
    cfg: SimConfig, batched_model: mjx.Model, params: ControllerParams, trial_keys, terrain_codes, heights, nan_mask
) -> tuple[Observation, TrialState]:
    """Simulate a batch of B trials for ``cfg.duration``; a pure function (jit it with ``cfg`` static).

    Args:
        cfg: static settings (a change recompiles).
        batched_model: the robot's ``mjx.Model`` with a trial axis on terrain, gravity and the
            physical fields (``batch_model``).
        params: ControllerParams with fields of shape (B,).
        trial_keys: (B,) typed JAX keys (``trial_keys``); streams 1 and 2 draw phases and heading.
        terrain_codes: (B,) int32 terrain codes.
        heights: (B, nrow, ncol) m, the terrain in ``batched_model`` (``terrain_batch``).
        nan_mask: (B,) bool; those trials start with NaN velocities (tests divergence handling).
    Returns:
        (observations with leading axes (B, T), final TrialState with leading axis B).
    """
    st = start(cfg, batched_model, params, trial_keys, terrain_codes, heights, nan_mask)
    return advance(cfg, batched_model, params, heights, st, jnp.int32(0), cfg.n_samples)


def simulate(cfg: SimConfig, model: mjx.Model, trial_keys, params: ControllerParams, terrain_codes, nan_mask):
    """Terrain, batched model and rollout of a batch of trials: :func:`rollout` from keys and codes.

    ``model``: ``mjx.put_model(build_model(cfg.robot))``; other arguments as :func:`rollout`.
    """
    heights = terrain_batch(cfg.robot.grid, trial_keys, terrain_codes, params)
    return rollout(
        cfg,
        batch_model(model, cfg, heights, terrain_codes, params),
        params,
        trial_keys,
        terrain_codes,
        heights,
        nan_mask,
    )


def _initial_state(cfg: SimConfig, m, key, params, heights, code) -> TrialState:
    idx, data0 = _robot_statics(cfg.robot)
    n = cfg.robot.n_segments
    rise, fall, _ = delays_in_steps(params, cfg.control_dt)
    ctrl, yaw, roll = sample_initial_phases(jax.random.fold_in(key, STREAM_PHASE), n, params, jnp.maximum(rise, fall))
    heading = cfg.heading_spread * jax.random.uniform(jax.random.fold_in(key, STREAM_POSE), (), minval=-1.0, maxval=1.0)
    qpos = jnp.asarray(m.qpos0, jnp.float32)
    qpos = qpos.at[3:7].set(jnp.array([jnp.cos(heading / 2), 0.0, 0.0, jnp.sin(heading / 2)]))
    qpos = qpos.at[idx.yaw_qpos].set(yaw).at[idx.roll_qpos].set(roll)
    data = data0.replace(qpos=qpos)
    data = mjx.kinematics(m, data)
    # Drop the robot so that its lowest foot clears the terrain under it.
    feet = data.geom_xpos[idx.foot_geom].reshape(-1, 3)
    r = dims.FOOT_RADIUS
    offsets = jnp.array([[0, 0], [r, r], [r, -r], [-r, r], [-r, -r]], jnp.float32)
    ground = jax.vmap(
        lambda f: jnp.max(terrain.height_at(heights, f[0] + offsets[:, 0], f[1] + offsets[:, 1], cfg.robot.grid))
    )(feet)
    lift = jnp.max(ground + r - feet[:, 2]) + cfg.drop_clearance
    lift = lift + jnp.where(code == terrain.FLOATING, cfg.floating_lift, 0.0)
    data = data0.replace(qpos=qpos.at[2].add(lift))
    setpoints = jnp.concatenate([yaw[:, None], roll], axis=1)
    profile = ProfileState(setpoints, jnp.zeros_like(setpoints))
    return TrialState(data, ctrl, profile, jnp.array(False), jnp.array(-1, jnp.int32), jnp.array(False))


def _control_and_step(cfg: SimConfig, m, st: TrialState, params, delays, step_index) -> TrialState:
    idx, _ = _robot_statics(cfg.robot)
    d = st.data
    sensors = fsm.Sensors(
        yaw=d.qpos[idx.yaw_qpos],
        roll=d.qpos[idx.roll_qpos],
        contact=d.sensordata[idx.touch_adr] > params.contact_threshold,
    )
    ctrl, targets = fsm.fsm_step(st.ctrl, sensors, params, delays)
    goal = jnp.concatenate([targets.yaw[:, None], targets.roll], axis=1)
    profile = profile_step(st.profile, goal, params.motor_max_speed, params.motor_max_accel, cfg.control_dt)
    d = d.replace(ctrl=profile.position.reshape(-1))
    for _ in range(cfg.control_decimation):
        d = mjx.step(m, d)
    bad = ~(jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)) & jnp.all(jnp.abs(d.qvel) < cfg.max_speed))
    new = TrialState(d, ctrl, profile, st.diverged, st.diverged_step, st.contact_cap_hit)
    frozen = st.diverged | bad
    kept = jax.tree_util.tree_map(lambda old, nw: jnp.where(frozen, old, nw), st, new)
    newly = bad & ~st.diverged
    return kept._replace(
        diverged=frozen,
        diverged_step=jnp.where(newly, step_index, st.diverged_step).astype(jnp.int32),
        contact_cap_hit=st.contact_cap_hit | (~frozen & _contact_cap_saturated(cfg, d)),
    )


def _contact_cap_saturated(cfg: SimConfig, d: mjx.Data) -> jax.Array:
    """() bool: in a group of contacts the cap cut down, every kept contact touches (distance < 0,
    the terrain pairs' margin), so a touching candidate may have been dropped. No cap: False.

    MJX caps the contacts of each condim separately, the deepest first, and lays the groups out
    by condim (``collision_driver.collision``); a group of exactly ``cap`` rows was capped (or
    had exactly that many candidates: then the flag errs on the safe side)."""
    cap = cfg.robot.physics.contact_cap
    if not cap:
        return jnp.array(False)
    _, data0 = _robot_statics(cfg.robot)
    dims_of_rows = np.asarray(data0._impl.contact.dim)  # static; MJX 3.x keeps contacts in _impl
    dist = d._impl.contact.dist
    hit = jnp.array(False)
    for dim in np.unique(dims_of_rows):
        rows = np.flatnonzero(dims_of_rows == dim)
        if len(rows) == cap:
            hit = hit | jnp.all(dist[rows] < 0.0)
    return hit


def _observe(cfg: SimConfig, st: TrialState, heights) -> Observation:
    idx, _ = _robot_statics(cfg.robot)
    d = st.data
    seg_pos = d.xpos[idx.seg_body]
    return Observation(
        seg_pos=seg_pos,
        seg_zaxis=d.xmat[idx.seg_body][:, :, 2],
        foot_pos=d.geom_xpos[idx.foot_geom],
        yaw=d.qpos[idx.yaw_qpos],
        roll=d.qpos[idx.roll_qpos],
        contact=d.sensordata[idx.touch_adr] > 0.0,
        yaw_code=st.ctrl.yaw_code.astype(jnp.int8),
        leg_code=st.ctrl.leg_code.astype(jnp.int8),
        ground_z=terrain.mean_height_under(heights, seg_pos[:, 0], seg_pos[:, 1], cfg.robot.grid),
        diverged=st.diverged,
        qpos=d.qpos if cfg.record_qpos else None,
    )


def simulate_start(cfg: SimConfig, model: mjx.Model, trial_keys, params: ControllerParams, terrain_codes, nan_mask):
    """The first state of :func:`simulate` (arguments as there)."""
    heights = terrain_batch(cfg.robot.grid, trial_keys, terrain_codes, params)
    mb = batch_model(model, cfg, heights, terrain_codes, params)
    return start(cfg, mb, params, trial_keys, terrain_codes, heights, nan_mask)


def simulate_block(
    cfg: SimConfig,
    model: mjx.Model,
    n_samples: int,
    trial_keys,
    params: ControllerParams,
    terrain_codes,
    st,
    first_sample,
):
    """:func:`advance` of a :func:`simulate_start` state by ``n_samples`` (static) samples; the
    terrain and batched model are rebuilt from the keys (cheap beside the physics steps)."""
    heights = terrain_batch(cfg.robot.grid, trial_keys, terrain_codes, params)
    mb = batch_model(model, cfg, heights, terrain_codes, params)
    return advance(cfg, mb, params, heights, st, first_sample, n_samples)


def trial_keys(root_seed: int, trial_ids) -> jax.Array:
    """Per-trial keys ``fold_in(key(root_seed), trial_id)``, shape (B,)."""
    root = jax.random.key(root_seed)
    return jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.asarray(trial_ids, jnp.uint32))

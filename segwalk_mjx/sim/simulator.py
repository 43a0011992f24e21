"""The ``Simulator``: :func:`~segwalk_mjx.sim.rollout.simulate` compiled once per robot shape.

It runs CPU batches as fixed-size sub-batches (``batch_block``), long trials as repeated
compiled time blocks (``time_block``), places batches on devices and returns numpy arrays. The
physics and control live in the pure functions of ``sim/rollout.py``.
"""

from __future__ import annotations

import functools
from types import SimpleNamespace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from segwalk_mjx.control.params import ControllerParams
from segwalk_mjx.model.builder import ModelIndex, build_model
from segwalk_mjx.sim import physical
from segwalk_mjx.sim.config import SimConfig
from segwalk_mjx.sim.quiet_mjx import mjx
from segwalk_mjx.sim.rollout import (
    Observation,
    TrialState,
    auto_batch_block,
    batch_model,
    initial_states,
    simulate,
    simulate_block,
    simulate_start,
    terrain_batch,
)

DEFAULT_SIM_CONFIG = SimConfig()


class Simulator:
    """Compiles :func:`simulate` for one robot shape once; call ``rollout`` with any batch of trials.

    Attributes: ``cfg`` (SimConfig), ``mj_model`` (MjModel), ``mx`` (its mjx.Model), ``index``
    (ModelIndex), ``batch_block`` (trials per CPU sub-batch, 0: the whole batch at once),
    ``time_block`` (observation samples per compiled time block, 0: the whole duration).

    With ``time_block`` > 0 a rollout is one compiled start and a compiled block of
    ``time_block`` samples dispatched again and again, so every trial length that is a multiple
    of it (``launch(..., n_samples=)``) reuses one compilation: on a GPU compiling a rollout
    costs more than simulating a chunk (docs/BENCHMARKS.md). A trial's numbers are the same
    either way on CPU (tested); on GPU they may differ in the last bits, as with batch size.
    """

    def __init__(self, cfg: SimConfig = DEFAULT_SIM_CONFIG, batch_block: int | None = None, time_block: int = 0):
        self.cfg = cfg
        if cfg.per_trial_physics:
            physical.check_base_robot(cfg.robot)
        self.mj_model: mujoco.MjModel = build_model(cfg.robot)
        self.index = ModelIndex.from_model(self.mj_model, cfg.robot.n_segments)
        if batch_block is None:
            batch_block = auto_batch_block(jax.default_backend(), self.mj_model.nv)
        if batch_block < 0:
            raise ValueError(f"batch_block={batch_block} must be >= 0 (0: the whole batch at once)")
        if time_block < 0:
            raise ValueError(f"time_block={time_block} must be >= 0 (0: the whole duration at once)")
        self.batch_block = int(batch_block)
        self.time_block = int(time_block)
        self.mx = mjx.put_model(self.mj_model)
        # The model is closed over, not passed: its arrays are constants of the compiled program.
        self._rollout = jax.jit(functools.partial(simulate, cfg, self.mx))
        self._start = jax.jit(functools.partial(simulate_start, cfg, self.mx))
        self._block = jax.jit(functools.partial(simulate_block, cfg, self.mx, self.time_block))
        self._initial = jax.jit(functools.partial(_initial_states_from_keys, cfg, self.mx))

    # ---- public ---------------------------------------------------------------------------
    def rollout(
        self, trial_keys, params: ControllerParams, terrain_codes, nan_mask=None, devices=None, n_samples=None
    ) -> dict:
        """Run a batch of trials.

        Args:
            trial_keys: (B,) typed JAX keys, one per trial (``fold_in(root, trial_id)``).
            params: ControllerParams with fields of shape (B,) (or scalars, broadcast).
            terrain_codes: (B,) int32 terrain codes (``terrain.TERRAIN_CODES``).
            nan_mask: optional (B,) bool; those trials start with NaN velocities (for testing
                divergence handling).
            devices: optional list of JAX devices. One device: the batch runs there (on CPU in
                sub-batches of ``batch_block``). Several: the batch is split over them with
                its trial axis sharded (B a multiple of their number; no sub-batches), and a
                trial's numbers may then differ from a one-device run in the last bits (the
                per-device batch compiles differently). The sweep engine never does this: it
                gives each device whole chunks.
            n_samples: observation samples per trial (None: ``cfg.n_samples``); other than
                that only with ``time_block`` > 0, as a multiple of it.
        Returns:
            dict of numpy arrays: every Observation field with leading axes (B, T), plus
            ``time`` (T,) s, ``diverged`` (B,) bool, ``diverged_step`` (B,) int32 (-1: never),
            ``diverged_series`` (B, T) bool, and with a
            ``PhysicsConfig.contact_cap`` ``contact_cap_hit`` (B,) bool.
        """
        return self.collect(self.launch(trial_keys, params, terrain_codes, nan_mask, devices, n_samples))

    def launch(self, trial_keys, params: ControllerParams, terrain_codes, nan_mask=None, devices=None, n_samples=None):
        """Start a rollout asynchronously (arguments as ``rollout``); ``collect`` waits for it."""
        n_samples = self._check_samples(n_samples)
        b = len(terrain_codes)
        if nan_mask is None:
            nan_mask = np.zeros(b, bool)
        if not self.cfg.per_trial_physics:
            physical.check_params_match_robot(params, self.cfg.robot)
        block = self.batch_block
        if block and (devices is None or len(devices) == 1):
            return self._launch_blocks(trial_keys, params, terrain_codes, nan_mask, devices, n_samples)
        params = ControllerParams(*[jnp.asarray(np.broadcast_to(v, (b,)), jnp.float32) for v in params])
        args = (trial_keys, params, jnp.asarray(terrain_codes, jnp.int32), jnp.asarray(nan_mask))
        if devices is not None and len(devices) > 1:
            args = shard_trials(args, devices)
        elif devices is not None:
            args = jax.device_put(args, devices[0])
        return _Blocks([self._dispatch(args, n_samples)], b, n_samples)

    def _check_samples(self, n_samples) -> int:
        if n_samples is None:
            n_samples = self.cfg.n_samples
        n_samples = int(n_samples)
        if self.time_block and (n_samples < 1 or n_samples % self.time_block):
            raise ValueError(f"n_samples={n_samples} must be a positive multiple of time_block={self.time_block}")
        if not self.time_block and n_samples != self.cfg.n_samples:
            raise ValueError(f"n_samples={n_samples} differs from cfg.n_samples={self.cfg.n_samples} (time_block=0)")
        return n_samples

    def _dispatch(self, args, n_samples: int):
        """(observation parts along time, final state) of one batch, dispatched asynchronously."""
        if not self.time_block:
            obs, final = self._rollout(*args)
            return [obs], final
        keys, params, codes, _ = args
        st, parts = self._start(*args), []
        for first in range(0, n_samples, self.time_block):
            obs, st = self._block(keys, params, codes, st, np.int32(first))
            parts.append(obs)
        return parts, st

    def _launch_blocks(self, trial_keys, params, terrain_codes, nan_mask, devices, n_samples):
        """One compiled rollout of ``batch_block`` trials, dispatched once per sub-batch (the last
        padded by repeating its last trial): a trial is computed by the same program whatever
        the batch it came in, and any batch size reuses that one compilation."""
        b, block = len(terrain_codes), self.batch_block
        take = np.minimum(np.arange(-(-b // block) * block), b - 1).reshape(-1, block)
        key_data = np.asarray(jax.random.key_data(trial_keys))
        impl = jax.random.key_impl(trial_keys)
        params = [np.asarray(np.broadcast_to(v, (b,)), np.float32) for v in params]
        codes, mask = np.asarray(terrain_codes, np.int32), np.asarray(nan_mask, bool)
        device = devices[0] if devices else None
        parts = []
        for idx in take:
            args = (key_data[idx], ControllerParams(*[v[idx] for v in params]), codes[idx], mask[idx])
            args = jax.device_put(args, device)
            parts.append(self._dispatch((jax.random.wrap_key_data(args[0], impl=impl), *args[1:]), n_samples))
        return _Blocks(parts, b, n_samples)

    def collect(self, launched) -> dict:
        """Numpy results of a ``launch``ed rollout (blocks until it is done)."""
        obs, final = launched.join()
        out = {k: v for k, v in obs._asdict().items() if v is not None}
        out["time"] = (np.arange(launched.n_samples) + 1) * self.cfg.sample_dt
        out["diverged"] = final.diverged
        out["diverged_step"] = final.diverged_step
        if self.cfg.robot.physics.contact_cap:
            out["contact_cap_hit"] = final.contact_cap_hit
        out["diverged_series"] = obs.diverged
        return out

    def compile_count(self) -> int:
        """Number of compiled variants of the rollout so far (for recompile tests)."""
        return self._rollout._cache_size() + self._start._cache_size() + self._block._cache_size()

    def terrain(self, trial_keys, terrain_codes, params: ControllerParams | None = None) -> jax.Array:
        """Per-trial heights (m), shape (B, nrow, ncol), exactly as the rollout draws them.

        ``params``: the trials' ControllerParams (scalar or (B,) fields; its terrain fields
        count; None: the defaults).
        """
        return terrain_batch(self.cfg.robot.grid, trial_keys, terrain_codes, params or ControllerParams())

    def initial_states(self, trial_keys, params: ControllerParams, terrain_codes) -> TrialState:
        """Initial TrialState batch, exactly as the rollout starts (for oracle tests against CPU MuJoCo)."""
        b = len(terrain_codes)
        params = ControllerParams(*[jnp.asarray(np.broadcast_to(v, (b,)), jnp.float32) for v in params])
        return self._initial(trial_keys, params, jnp.asarray(terrain_codes, jnp.int32))


def _initial_states_from_keys(cfg: SimConfig, model: mjx.Model, trial_keys, params, terrain_codes) -> TrialState:
    heights = terrain_batch(cfg.robot.grid, trial_keys, terrain_codes, params)
    mb = batch_model(model, cfg, heights, terrain_codes, params)
    return initial_states(cfg, mb, params, trial_keys, terrain_codes, heights)


class _Blocks(NamedTuple):
    """Dispatched rollouts of one launch: per sub-batch of trials (in order) a list of
    observation parts along time and the final state; ``join`` waits for them."""

    parts: list  # [(list of Observation, final TrialState)] per sub-batch
    size: int  # real trials (the rest of the last sub-batch is padding)
    n_samples: int  # observation samples per trial

    def join(self) -> tuple[Observation, SimpleNamespace]:
        def along_time(arrays):
            return None if arrays[0] is None else np.concatenate([np.asarray(a) for a in arrays], axis=1)

        def along_trials(arrays):
            return None if arrays[0] is None else np.concatenate(arrays)[: self.size]

        per_batch = [Observation(*[along_time(f) for f in zip(*obs, strict=True)]) for obs, _ in self.parts]
        obs = Observation(*[along_trials(f) for f in zip(*per_batch, strict=True)])
        finals = [f for _, f in self.parts]
        final = SimpleNamespace(
            diverged=along_trials([np.asarray(f.diverged) for f in finals]),
            diverged_step=along_trials([np.asarray(f.diverged_step) for f in finals]),
            contact_cap_hit=along_trials([np.asarray(f.contact_cap_hit) for f in finals]),
        )
        return obs, final


def shard_trials(tree, devices):
    """Place every array of ``tree`` with its leading (trial) axis split across ``devices``."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.asarray(devices), ("trials",))
    sharding = NamedSharding(mesh, PartitionSpec("trials"))
    leaves = jax.tree_util.tree_leaves(tree)
    if leaves and leaves[0].shape[0] % len(devices):
        raise ValueError(f"batch of {leaves[0].shape[0]} trials does not split over {len(devices)} devices")
    return jax.tree_util.tree_map(lambda x: jax.device_put(x, sharding), tree)

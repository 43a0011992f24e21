"""Rows (c) and (d) of ``segwalk bench``: CPU MuJoCo on all host cores, on the first trials of
rows (a) and (b) (``engine_trials``: the same initial states and per-trial terrains), (c) open
loop in ``mujoco.rollout``, (d) the paper's way, the reference FSM in Python, a process per core."""

from __future__ import annotations

import multiprocessing as mp
import os
import time

import numpy as np

from segwalk_mjx.bench.bench import BenchSettings, _median_time
from segwalk_mjx.control.params import ControllerParams
from segwalk_mjx.model.builder import RobotConfig
from segwalk_mjx.terrain.kinds import TERRAIN_CODES


def engine_trials(robot: RobotConfig, terrain: str, n: int, seconds: float) -> list[dict]:
    """The first ``n`` trials of rows (a) and (b) (seed 0, trial ids 0..n-1), as CPU MuJoCo needs
    them: ``qpos`` (nq,) float64 and ``ctrl0`` (nu,) setpoints of the engine's initial state, its
    FSM ``codes`` (yaw_code, yaw_steps, leg_code, stance_target), the trial's terrain ``heights``
    (nrow, ncol) m and ``gravity_z`` m/s^2. Rows (c) and (d) run these, so every row of a table
    simulates the same trials from the same states on the same ground."""
    from segwalk_mjx.model import dims
    from segwalk_mjx.sim.rollout import SimConfig, trial_keys
    from segwalk_mjx.sim.simulator import Simulator

    sim = Simulator(SimConfig(robot=robot, duration=seconds))
    keys = trial_keys(0, np.arange(n))
    codes = np.full(n, TERRAIN_CODES[terrain])
    st = sim.initial_states(keys, ControllerParams(), codes)
    heights = np.asarray(sim.terrain(keys, codes), np.float64)
    gravity_z = 0.0 if terrain == "floating" else -dims.GRAVITY
    return [
        dict(
            qpos=np.asarray(st.data.qpos[b], np.float64),
            ctrl0=np.asarray(st.profile.position[b], np.float64).reshape(-1),
            codes=tuple(np.asarray(x[b]) for x in st.ctrl),
            heights=heights[b],
            gravity_z=gravity_z,
        )
        for b in range(n)
    ]


def cpu_rollout_batch() -> int:
    """Trials of row (c): 8 per host core."""
    return (os.cpu_count() or 1) * 8


def cpu_reference_batch(s: BenchSettings) -> int:
    """Trials of row (d): ``cpu_trials_per_core`` per host core."""
    return (os.cpu_count() or 1) * s.cpu_trials_per_core


def bench_cpu_rollout(robot: RobotConfig, trials: list[dict], s: BenchSettings) -> dict:
    """(c): ``mujoco.rollout`` on every core, one model per trial (its own terrain), from the
    engine's initial states (``trials``: ``engine_trials``, at least ``cpu_rollout_batch()``),
    with the open-loop controls of row (b)."""
    import copy

    import mujoco
    from mujoco import rollout

    from segwalk_mjx.model.builder import build_model
    from segwalk_mjx.terrain.generators import to_hfield_data

    nthread = os.cpu_count() or 1
    batch = cpu_rollout_batch()
    trials = trials[:batch]
    base = build_model(robot)
    models, init = [], []
    d = mujoco.MjData(base)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    for trial in trials:
        m = copy.copy(base)  # an independent MjModel; compiling one per trial costs 0.2 s each
        m.hfield_data[:] = np.asarray(to_hfield_data(trial["heights"], robot.grid))
        m.opt.gravity[:] = (0.0, 0.0, trial["gravity_z"])
        models.append(m)
        mujoco.mj_resetData(m, d)
        d.qpos[:] = trial["qpos"]
        state = np.zeros(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, state, spec)
        init.append(state)
    init = np.asarray(init)
    datas = [mujoco.MjData(base) for _ in range(nthread)]
    n_steps = int(round(s.cpu_seconds / robot.physics.timestep))
    t = np.arange(n_steps) * robot.physics.timestep
    phase = np.linspace(0, 2 * np.pi, base.nu)
    ctrl0 = np.asarray([trial["ctrl0"] for trial in trials])  # (batch, nu)
    ctrl = ctrl0[:, None, :] + 0.3 * np.sin(2 * np.pi * 0.8 * t[None, :, None] + phase)  # as row (b)
    rollout.rollout(models[:nthread], datas, init[:nthread], ctrl[:nthread, :10], persistent_pool=True)
    out = {}

    def go():
        st, _ = rollout.rollout(models, datas, init, ctrl, persistent_pool=True)
        out["st"] = st

    med = _median_time(go, s.repeats)
    bad = int((~np.isfinite(out["st"][:, -1]).all(axis=1)).sum())
    return dict(
        row="c_cpu_mujoco_rollout",
        batch=batch,
        n_steps=n_steps,
        threads=nthread,
        steps_per_s=batch * n_steps / med,
        wall_s=med,
        diverged=bad,
    )


def _cpu_only_jax():
    """Pool initializer: the workers' JAX (terrain generation) must not touch the GPU."""
    import jax

    jax.config.update("jax_platforms", "cpu")


def _reference_worker(args):
    """One trial of CPU MuJoCo stepped from Python with the reference FSM (``CpuReferenceRunner``)."""
    robot, seconds, trial = args
    from segwalk_mjx.sim.config import SimConfig
    from segwalk_mjx.sim.cpu import CpuReferenceRunner

    runner = CpuReferenceRunner(SimConfig(robot=robot, duration=seconds))
    t0 = time.perf_counter()
    out = runner.run(trial["qpos"], trial["codes"], ControllerParams(), trial["heights"], trial["gravity_z"])
    return runner.cfg.n_steps, time.perf_counter() - t0, not out["diverged"]


def bench_cpu_reference(robot: RobotConfig, trials: list[dict], s: BenchSettings) -> dict:
    """(d): one process per core, each stepping whole trials of the engine (``trials``:
    ``engine_trials``, at least ``cpu_reference_batch(s)``: the same initial states and terrains)
    with the reference controller. The rate counts stepping time only (model build excluded) and
    assumes the processes scale perfectly: nproc x steps / summed stepping time, an upper bound
    for this baseline."""
    nproc = os.cpu_count() or 1
    jobs = [(robot, s.cpu_seconds, trial) for trial in trials[: cpu_reference_batch(s)]]
    ctx = mp.get_context("spawn")
    with ctx.Pool(nproc, initializer=_cpu_only_jax) as pool:
        pool.map(_reference_worker, jobs[:nproc])  # warm-up: imports, JAX init, model build
        t0 = time.perf_counter()
        res = pool.map(_reference_worker, jobs)
        wall = time.perf_counter() - t0
    steps = sum(r[0] for r in res)
    stepping = sum(r[1] for r in res)
    return dict(
        row="d_cpu_reference_fsm",
        batch=len(jobs),
        processes=nproc,
        steps=steps,  # physics steps of all trials
        stepping_s=stepping,  # summed stepping time of all processes
        steps_per_s=nproc * steps / stepping,
        steps_per_s_wall=steps / wall,
        wall_s=wall,
        diverged=sum(not r[2] for r in res),
    )

"""``segwalk bench``: throughput of the engine against its alternatives, side by side, one host.

Rows (env-steps/s = trials x physics steps / wall second; sim s per wall s = that x dt):
  (a) engine: FSM + motor profile + MJX physics + per-trial terrain + observations, at each batch;
  (b) bare ``mjx.step`` on the same batched model with open-loop sinusoidal controls (ceiling);
  (c) CPU MuJoCo ``mujoco.rollout`` on all host cores, same model/solver, the open-loop controls of (b);
  (d) the paper's way: CPU MuJoCo stepped from Python with the reference FSM, one process per core;
  (c) and (d) run the first trials of (a) and (b): the same initial states and per-trial terrains
  (``cpu_rows.engine_trials``), so the rows differ in the stepping only;
  (e) with ``--end-to-end SWEEP``: that sweep end to end through ``segwalk run``'s code (end_to_end.py),
  its results kept with ``--end-to-end-out DIR`` (for ``segwalk compare``).
``--skip-bare``, ``--skip-feet-only`` and ``--skip-cpu`` leave rows out (a solver lever's rows need
only (a)).
Every row also reports whether any trial diverged (a diverging configuration is flagged, never
reported as fast). Timings are medians of ``repeats`` runs after a warm-up call; the warm-up
call's extra time is the compile time.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import statistics
import time

import numpy as np

from segwalk_mjx.control.params import ControllerParams
from segwalk_mjx.model.builder import PhysicsConfig, RobotConfig
from segwalk_mjx.terrain.kinds import TERRAIN_CODES


@dataclasses.dataclass
class BenchSettings:
    segments: tuple = (3, 8)
    terrains: tuple = ("flat", "rough")
    batches: tuple = (1024, 4096, 16384)
    seconds: float = 2.0  # simulated per trial in (a), (b)
    cpu_seconds: float = 2.0  # simulated per trial in (c), (d)
    cpu_trials_per_core: int = 2
    repeats: int = 3
    iterations: int = 4
    ls_iterations: int = 8
    contact_cap: int = 0  # physics.contact_cap of every row's model (0: none)
    jacobian: str = "auto"  # physics.jacobian of every row's model: auto | dense | sparse
    flex_armature: float | None = None  # physics.flex_armature of every row's model, kg m^2 (None: shipped)
    obs_every: int = 20
    skip_cpu: bool = False
    skip_bare: bool = False  # skip rows (b) (a lever's rows compare engines, not the ceiling)
    skip_feet_only: bool = False  # skip the feet-only engine row at the largest batch
    compile_cache: bool = False  # also time cold vs warm persistent-cache compiles (2 subprocesses)
    end_to_end: str | None = None  # sweep file for row (e), run as `segwalk run` runs it
    end_to_end_trials: int | None = None  # trials per case of that sweep (None: the file's)
    end_to_end_out: str | None = None  # keep row (e)'s results here (None: a temporary directory)


def physics_config(s: BenchSettings) -> PhysicsConfig:
    """The physics of every row's model: the settings' solver, cap, Jacobian and hinge armature."""
    armature = {} if s.flex_armature is None else {"flex_armature": s.flex_armature}
    return PhysicsConfig(
        iterations=s.iterations,
        ls_iterations=s.ls_iterations,
        contact_cap=s.contact_cap,
        jacobian=s.jacobian,
        **armature,
    )


def robot_config(s: BenchSettings, n_segments: int) -> RobotConfig:
    """The robot every row of ``n_segments`` is built from, with the settings' physics."""
    return RobotConfig(n_segments, physics=physics_config(s))


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _peak_bytes():
    import jax

    try:
        stats = jax.devices()[0].memory_stats() or {}
        return stats.get("peak_bytes_in_use")
    except Exception:  # CPU backends may not report
        return None


def bench_engine(robot: RobotConfig, terrain: str, batch: int, s: BenchSettings) -> dict:
    from segwalk_mjx.sim.rollout import SimConfig, trial_keys
    from segwalk_mjx.sim.simulator import Simulator

    sim = Simulator(SimConfig(robot=robot, duration=s.seconds, obs_every=s.obs_every))
    keys = trial_keys(0, np.arange(batch))
    codes = np.full(batch, TERRAIN_CODES[terrain])
    params = ControllerParams()
    peak_before = _peak_bytes()
    t0 = time.perf_counter()
    out = sim.rollout(keys, params, codes)
    first = time.perf_counter() - t0
    med = _median_time(lambda: sim.rollout(keys, params, codes), s.repeats)
    steps = batch * sim.cfg.n_steps
    return dict(
        row="a_engine",
        batch=batch,
        n_steps=sim.cfg.n_steps,  # physics steps per trial
        steps_per_s=steps / med,
        wall_s=med,
        compile_s=max(0.0, first - med),
        diverged=int(out["diverged"].sum()),
        # With physics.contact_cap: trials where the cap may have dropped a touching contact (a
        # cap row is only faster physics if this is 0, or the comparison of sweeps says it does not matter).
        contact_cap_hit=int(out["contact_cap_hit"].sum()) if "contact_cap_hit" in out else None,
        peak_bytes_per_env=_row_peak(peak_before, _peak_bytes(), batch),
    )


def _row_peak(before, after, batch):
    """Peak device bytes per trial of one row. The allocator keeps one peak for the process, so a
    row whose peak stays below an earlier row's has no measurement (None), rather than that one."""
    if not after or (before and after <= before):
        return None
    return after / batch


def bench_bare_mjx(robot: RobotConfig, terrain: str, batch: int, s: BenchSettings) -> dict:
    import jax
    import jax.numpy as jnp

    from segwalk_mjx.sim.quiet_mjx import mjx
    from segwalk_mjx.sim.rollout import SimConfig, batch_model, batched_axes, trial_keys
    from segwalk_mjx.sim.simulator import Simulator

    sim = Simulator(SimConfig(robot=robot, duration=s.seconds, obs_every=s.obs_every))
    keys = trial_keys(0, np.arange(batch))
    codes = jnp.full(batch, TERRAIN_CODES[terrain], jnp.int32)
    params = ControllerParams(*[jnp.full(batch, v, jnp.float32) for v in ControllerParams()])
    st0 = sim.initial_states(keys, params, codes)
    heights = sim.terrain(keys, codes)
    mb = batch_model(sim.mx, sim.cfg, heights, codes, params)
    axes = batched_axes(sim.mx)
    n_steps = sim.cfg.n_steps
    phase = jnp.linspace(0, 2 * np.pi, sim.mj_model.nu)
    qpos_ctrl0 = st0.profile.position.reshape(batch, -1)

    # Only the per-trial fields are arguments, the shared model is closed over as in the engine:
    # a closed-over batched model became 3.5 GB of constants at batch 8,192 on the GPU
    # (2026-12-22), and its compile ran past the call's limit.
    per_trial = {"hfield_data": mb.hfield_data, "opt.gravity": mb.opt.gravity}

    @jax.jit
    def run(per_trial, qpos_ctrl0, d):
        m = sim.mx.tree_replace(per_trial)

        def step(d, t):
            ctrl = qpos_ctrl0 + 0.3 * jnp.sin(2 * np.pi * 0.8 * t * sim.cfg.dt + phase)
            d = jax.vmap(mjx.step, in_axes=(axes, 0))(m, d.replace(ctrl=ctrl))
            return d, None

        d, _ = jax.lax.scan(step, d, jnp.arange(n_steps))
        return d

    # On CPU the batch runs in the engine's sub-batches (sim.batch_block, the last one padded by
    # repeating its last trial): one program over the whole batch hangs XLA:CPU's thread pool
    # in its batched Cholesky once batch x nv^3 is large (sim.rollout.auto_batch_block; 2 of 4
    # runs at 3 segments and batch 32 never finished on the 2-core VM).
    block = min(sim.batch_block or batch, batch)
    whole = (per_trial, qpos_ctrl0, st0.data)
    inputs = [whole]
    if block < batch:
        blocks = np.minimum(np.arange(-(-batch // block) * block), batch - 1).reshape(-1, block)
        inputs = [jax.tree.map(lambda x, i=i: x[i], whole) for i in blocks]

    def run_all():
        outs = [run(*args) for args in inputs]
        jax.block_until_ready([o.qpos for o in outs])
        return jnp.concatenate([o.qpos for o in outs])[:batch]

    t0 = time.perf_counter()
    qpos = run_all()
    first = time.perf_counter() - t0
    med = _median_time(run_all, s.repeats)
    bad = int((~jnp.isfinite(qpos).all(axis=1)).sum())
    return dict(
        row="b_bare_mjx_step",
        batch=batch,
        n_steps=n_steps,
        steps_per_s=batch * n_steps / med,
        wall_s=med,
        compile_s=max(0.0, first - med),
        diverged=bad,
    )


_COMPILE_PROBE = """
import os, sys, time
import jax
jax.config.update("jax_compilation_cache_dir", sys.argv[2])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
import numpy as np
from segwalk_mjx.control.params import ControllerParams
from segwalk_mjx.model.builder import RobotConfig
from segwalk_mjx.sim.rollout import SimConfig, trial_keys
from segwalk_mjx.sim.simulator import Simulator
sim = Simulator(SimConfig(robot=RobotConfig(int(sys.argv[1])), duration=0.2))
t0 = time.perf_counter()
sim.rollout(trial_keys(0, np.arange(4)), ControllerParams(), np.full(4, 2))
print("FIRST_CALL_S", time.perf_counter() - t0)
"""


def bench_compile_cache(n_segments: int) -> dict:
    """Time the first rollout call (compile + a 0.2 s run) in a fresh process, twice, sharing a new
    persistent compilation cache: the first is cold, the second reads the cache."""
    import subprocess
    import sys
    import tempfile

    times = []
    with tempfile.TemporaryDirectory() as cache:
        for _ in range(2):
            res = subprocess.run(
                [sys.executable, "-c", _COMPILE_PROBE, str(n_segments), cache],
                capture_output=True,
                text=True,
                check=True,
            )
            line = [ln for ln in res.stdout.splitlines() if ln.startswith("FIRST_CALL_S")][-1]
            times.append(float(line.split()[1]))
    return dict(n_segments=n_segments, cold_first_call_s=times[0], warm_cache_first_call_s=times[1])


def check_settings(s: BenchSettings) -> None:
    """What fails before anything compiles: the robots every row is built from (ValueError), row
    (e)'s sweep file (SweepError) and its results directory (FileExistsError)."""
    for n in s.segments:
        robot_config(s, n)
    if s.end_to_end:
        from segwalk_mjx.bench.end_to_end import check_out_dir
        from segwalk_mjx.sweep.config import load_sweep

        load_sweep(s.end_to_end, trials=s.end_to_end_trials)
        check_out_dir(s.end_to_end_out)


def run_bench(s: BenchSettings, out_path: str | None = None, log=print) -> dict:
    import jax
    import mujoco

    from segwalk_mjx.sweep.runtime import git_info

    check_settings(s)
    rows = []
    dev = jax.devices()[0]
    git = git_info()
    # What the numbers belong to, in every save: a run cut off by a time limit still names them.
    identity = dict(
        date=time.strftime("%Y-%m-%d %H:%M:%S"),
        device=getattr(dev, "device_kind", str(dev)),
        platform=dev.platform,
        host_cpus=os.cpu_count(),
        host=platform.node(),
        versions=dict(jax=jax.__version__, mujoco=mujoco.__version__),
        git=git,  # commit (and whether the tree was dirty) the numbers belong to
        git_commit=git["commit"],
    )

    def save(partial=True):
        for r in rows:
            r["env_steps_per_s"] = r["steps_per_s"]  # the field name of the record format (issue 12)
        if out_path:
            with open(out_path, "w") as f:
                record = dict(partial=partial, **identity, settings=dataclasses.asdict(s), rows=rows)
                json.dump(record, f, indent=1, default=float)

    for n in s.segments:
        robot = robot_config(s, n)
        for terrain in s.terrains:
            case = dict(n_segments=n, terrain=terrain)
            for b in s.batches:
                for fn in (bench_engine,) + (() if s.skip_bare else (bench_bare_mjx,)):
                    r = {**case, **fn(robot, terrain, b, s)}
                    rows.append(r)
                    log(_fmt(r))
                    save()
            # The price of body contact: the same engine with only the feet colliding (target: the
            # full model at most 25% slower, issue 11), at the largest batch.
            if not s.skip_feet_only:
                feet_only = dataclasses.replace(robot, body_contact=False)
                r = {**case, **bench_engine(feet_only, terrain, max(s.batches), s), "row": "a_engine_feet_only"}
                rows.append(r)
                log(_fmt(r))
                save()
            if not s.skip_cpu:
                from segwalk_mjx.bench.cpu_rows import (
                    bench_cpu_reference,
                    bench_cpu_rollout,
                    cpu_reference_batch,
                    cpu_rollout_batch,
                    engine_trials,
                )

                # One set of engine trials for both CPU rows (one initial-state compile).
                trials = engine_trials(robot, terrain, max(cpu_rollout_batch(), cpu_reference_batch(s)), s.cpu_seconds)
                for fn in (bench_cpu_rollout, bench_cpu_reference):
                    r = {**case, **fn(robot, trials, s)}
                    rows.append(r)
                    log(_fmt(r))
                    save()
    if s.end_to_end:
        from segwalk_mjx.bench.end_to_end import bench_end_to_end, kernel_share

        r = bench_end_to_end(s.end_to_end, s.end_to_end_trials, out_dir=s.end_to_end_out)
        # Rows (a) ran physics_config(s): a sweep with any other (solver, cap, armature,
        # timestep, friction) gets no kernel share rather than one against another model.
        r["kernel_share"] = kernel_share(r, rows, dataclasses.asdict(physics_config(s)))
        rows.append(r)
        log(
            _fmt(r)
            + f" wall {r['wall_s']:.1f}s"
            + (f" kernel share {r['kernel_share']:.2f}" if r["kernel_share"] else "")
        )
        save()
    record = dict(**identity, settings=dataclasses.asdict(s), rows=rows)
    if s.compile_cache:
        record["compile_cache"] = [bench_compile_cache(n) for n in s.segments]
        for c in record["compile_cache"]:
            log(
                f"N={c['n_segments']} first rollout call: cold {c['cold_first_call_s']:.1f} s, "
                f"warm persistent cache {c['warm_cache_first_call_s']:.1f} s"
            )
    _ratios(record)
    log(table(record))
    if out_path:
        with open(out_path, "w") as f:
            json.dump(record, f, indent=1, default=float)
    return record


def _ratios(record):
    """Per (N, terrain): engine at its best batch vs (b) at the same batch, (c) and (d)."""
    out = []
    kernel_rows = [r for r in record["rows"] if isinstance(r["n_segments"], int)]  # (e) spans robot lengths
    keys = sorted({(r["n_segments"], r["terrain"]) for r in kernel_rows})
    for n, terr in keys:
        rows = [r for r in kernel_rows if (r["n_segments"], r["terrain"]) == (n, terr)]
        eng = [r for r in rows if r["row"] == "a_engine"]
        if not eng:
            continue
        best = max(eng, key=lambda r: r["steps_per_s"])
        bare = [r for r in rows if r["row"] == "b_bare_mjx_step" and r["batch"] == best["batch"]]
        cpu = {r["row"]: r for r in rows if r["row"].startswith(("c_", "d_"))}
        out.append(
            dict(
                n_segments=n,
                terrain=terr,
                best_batch=best["batch"],
                engine_steps_per_s=best["steps_per_s"],
                vs_bare_mjx=best["steps_per_s"] / bare[0]["steps_per_s"] if bare else None,
                vs_cpu_rollout=best["steps_per_s"] / cpu["c_cpu_mujoco_rollout"]["steps_per_s"]
                if "c_cpu_mujoco_rollout" in cpu
                else None,
                vs_cpu_reference=best["steps_per_s"] / cpu["d_cpu_reference_fsm"]["steps_per_s"]
                if "d_cpu_reference_fsm" in cpu
                else None,
            )
        )
    record["ratios"] = out


def _fmt(r):
    extra = f" compile {r['compile_s']:.1f}s" if "compile_s" in r else ""
    mem = f" mem/env {r['peak_bytes_per_env'] / 1e3:.0f} kB" if r.get("peak_bytes_per_env") else ""
    cap = f" cap hit {r['contact_cap_hit']}" if r.get("contact_cap_hit") is not None else ""
    return (
        f"N={r['n_segments']} {r['terrain']:6s} {r['row']:22s} batch {r['batch']:6d} "
        f"{r['steps_per_s']:12,.0f} steps/s diverged {r['diverged']}{cap}{extra}{mem}"
    )


def table(record) -> str:
    lines = [
        f"device: {record['device']} ({record['platform']}), host CPUs {record['host_cpus']}, "
        f"jax {record['versions']['jax']}, mujoco {record['versions']['mujoco']}",
        "| N | terrain | row | batch | env-steps/s | sim-s/wall-s | diverged | compile s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    dt = 0.002
    for r in record["rows"]:
        comp = f"{r['compile_s']:.1f}" if "compile_s" in r else "-"
        lines.append(
            f"| {r['n_segments']} | {r['terrain']} | {r['row']} | {r['batch']} | {r['steps_per_s']:,.0f} | "
            f"{r['steps_per_s'] * dt:,.0f} | {r['diverged']} | {comp} |"
        )
    lines += [
        "",
        "| N | terrain | best batch | engine env-steps/s | / bare mjx.step | / CPU rollout | / CPU reference FSM |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for q in record.get("ratios", []):

        def f(x):
            return "-" if x is None else f"{x:.2f}"

        lines.append(
            f"| {q['n_segments']} | {q['terrain']} | {q['best_batch']} | {q['engine_steps_per_s']:,.0f} | "
            f"{f(q['vs_bare_mjx'])} | {f(q['vs_cpu_rollout'])} | {f(q['vs_cpu_reference'])} |"
        )
    return "\n".join(lines)

"""Which trials diverge at a given solver setting, and which model change stops it: CPU MuJoCo
(float64, C) stepping the reference FSM, from the engine's own initial states and terrains
(``bench.cpu_rows.engine_trials``, seed 0), checked every physics step. docs/BENCHMARKS.md ("Why 2 / 4
iterations diverge") quotes its runs.

    python scripts/cpu_divergence.py --segments 8 --trials 128 --iterations 2 --ls-iterations 4
    python scripts/cpu_divergence.py --segments 8 --trials 128 --iterations 2 --ls-iterations 4 --flex-armature 1e-3

A trial diverges at the first step with a non-finite state, a joint speed above ``--max-speed``
(SimConfig.max_speed, 100) or one of MuJoCo's bad-acceleration/velocity/position warnings (on
which CPU MuJoCo resets its data). Prints one JSON summary: diverged count, their first
divergence steps, the fastest joints, the mean solver iterations per step and, for the trials
that did not diverge, the mean forward displacement of the segments' centroid (m); ``--json``
also keeps each trial's displacement, for paired comparisons of two settings on the same trials.
"""

from __future__ import annotations

import argparse
import json
import pickle
import time
from pathlib import Path

import numpy as np

BAD_WARNINGS = ("mjWARN_BADQACC", "mjWARN_BADQVEL", "mjWARN_BADQPOS")


def _trials(segments: int, terrain: str, n: int, seconds: float, cache_dir: Path) -> list[dict]:
    """``bench.cpu_rows.engine_trials``, cached: producing them compiles the engine's initial states (~1 min on CPU)."""
    from segwalk_mjx.bench.cpu_rows import engine_trials
    from segwalk_mjx.model.builder import RobotConfig

    path = cache_dir / f"trials_{segments}seg_{terrain}_{n}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    trials = engine_trials(RobotConfig(segments), terrain, n, seconds)
    cache_dir.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(trials))
    return trials


def _model(a):
    """The robot's MjModel with the command line's changes: the hinge armature through
    ``physics.flex_armature``, the hinge damping through ``dims`` before the build, contact and
    integrator settings into the compiled model."""
    import mujoco

    import segwalk_mjx.model.dims as dims
    from segwalk_mjx.model.builder import PhysicsConfig, RobotConfig, build_model

    if a.flex_damping is not None:
        dims.FLEX_DAMPING = a.flex_damping  # N m s/rad
    optional = {"timestep": a.timestep, "flex_armature": a.flex_armature}
    physics = PhysicsConfig(
        iterations=a.iterations,
        ls_iterations=a.ls_iterations,
        cone=a.cone,
        **{k: v for k, v in optional.items() if v is not None},
    )
    robot = RobotConfig(a.segments, physics=physics, body_contact=not a.no_body_contact)
    m = build_model(robot)
    if a.integrator:
        m.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{a.integrator.upper()}")
    colliding = (m.geom_contype != 0) | (m.geom_conaffinity != 0)
    if a.solref_timeconst is not None:
        m.geom_solref[colliding, 0] = a.solref_timeconst
    if a.solimp is not None:
        m.geom_solimp[colliding, :3] = a.solimp
    return robot, m


def run(a) -> dict:
    import mujoco

    from segwalk_mjx.control.params import ControllerParams
    from segwalk_mjx.control.reference import ReferenceProfile, controller_from_codes
    from segwalk_mjx.model.builder import ModelIndex
    from segwalk_mjx.terrain import generators as terrain

    trials = _trials(a.segments, a.terrain, a.trials, 1.0, Path(a.cache_dir))
    robot, m = _model(a)
    d = mujoco.MjData(m)
    mujoco.mj_setConst(m, d)
    idx = ModelIndex.from_model(m, a.segments)
    params = ControllerParams()
    dt = m.opt.timestep
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.dof_jntid[i]) for i in range(m.nv)]
    bad = [getattr(mujoco.mjtWarning, w) for w in BAD_WARNINGS]
    diverged, iterations = [], []
    displacement = [None] * len(trials)  # m per trial, None where it diverged
    t0 = time.perf_counter()
    for k, tr in enumerate(trials):
        m.hfield_data[:] = np.asarray(terrain.to_hfield_data(tr["heights"], robot.grid))
        m.opt.gravity[:] = (0.0, 0.0, tr["gravity_z"])
        mujoco.mj_resetData(m, d)
        d.qpos[:] = tr["qpos"]
        mujoco.mj_forward(m, d)
        x0 = d.xpos[idx.seg_body, 0].mean()
        fsm = controller_from_codes(*tr["codes"], params=params, control_dt=dt)
        profiles = [
            [ReferenceProfile(d.qpos[idx.yaw_qpos[i]])]
            + [ReferenceProfile(d.qpos[idx.roll_qpos[i, j]]) for j in range(2)]
            for i in range(a.segments)
        ]
        solver_iterations = 0
        for step in range(int(round(a.seconds / dt))):
            contact = d.sensordata[idx.touch_adr] > params.contact_threshold
            yaw_target, roll_target = fsm.step(d.qpos[idx.yaw_qpos], d.qpos[idx.roll_qpos], contact)
            for i in range(a.segments):
                speed, accel = params.motor_max_speed, params.motor_max_accel
                d.ctrl[idx.yaw_act[i]] = profiles[i][0].step(yaw_target[i], speed, accel, dt)
                for j in range(2):
                    d.ctrl[idx.roll_act[i, j]] = profiles[i][1 + j].step(roll_target[i][j], speed, accel, dt)
            last_qvel = d.qvel.copy()
            mujoco.mj_step(m, d)
            solver_iterations += int(d.solver_niter[0])
            finite = np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
            if any(d.warning[w].number for w in bad) or not finite or np.abs(d.qvel).max() > a.max_speed:
                fastest = np.argsort(-np.abs(last_qvel))[:4]
                diverged.append(
                    dict(
                        trial=k, step=step, fastest_before=[(names[i], round(float(last_qvel[i]), 1)) for i in fastest]
                    )
                )
                break
        else:
            displacement[k] = float(d.xpos[idx.seg_body, 0].mean() - x0)
        iterations.append(solver_iterations / (step + 1))
    return dict(
        settings={k: v for k, v in vars(a).items() if v not in (None, False) and k != "json"},
        trials=len(trials),
        diverged=len(diverged),
        first_divergence_steps=[r["step"] for r in diverged],
        diverged_trials=diverged[:8],
        mean_displacement_m=float(np.mean(done)) if (done := [x for x in displacement if x is not None]) else None,
        displacement_m=displacement,
        mean_solver_iterations_per_step=float(np.mean(iterations)),
        wall_s=round(time.perf_counter() - t0, 1),
    )


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--segments", type=int, default=8)
    p.add_argument("--terrain", default="rough")
    p.add_argument("--trials", type=int, default=128)
    p.add_argument("--seconds", type=float, default=1.0)
    p.add_argument("--iterations", type=int, default=2)
    p.add_argument("--ls-iterations", type=int, default=4)
    p.add_argument("--max-speed", type=float, default=100.0, help="rad/s or m/s (SimConfig.max_speed)")
    p.add_argument("--flex-armature", type=float, help="compliant-hinge armature, kg m^2 (shipped 1e-4)")
    p.add_argument("--flex-damping", type=float, help="compliant-hinge damping, N m s/rad")
    p.add_argument("--timestep", type=float, help="s (shipped 0.002)")
    p.add_argument("--integrator", choices=["euler", "implicitfast", "implicit"])
    p.add_argument("--solref-timeconst", type=float, help="contact solref time constant, s (shipped 0.005)")
    p.add_argument("--solimp", type=float, nargs=3, metavar=("D0", "DWIDTH", "WIDTH"), help="contact solimp")
    p.add_argument("--cone", default="pyramidal", choices=["pyramidal", "elliptic"])
    p.add_argument("--no-body-contact", action="store_true", help="feet-only collisions")
    p.add_argument("--cache-dir", default="runs/divergence_trials", help="where the engine's trials are cached")
    p.add_argument("--json", help="also write the summary here")
    a = p.parse_args(argv)
    summary = run(a)
    print(json.dumps({k: v for k, v in summary.items() if k != "displacement_m"}))
    if a.json:
        Path(a.json).write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()

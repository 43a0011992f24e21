"""CPU MJX experiments behind docs/BENCHMARKS.md on the contact cap and the solver iterations.

    python scripts/solver_experiments.py contact-cap --segments 8 --seconds 2 --caps 0 32
    python scripts/solver_experiments.py divergence --iterations 1 --ls-iterations 4 [--flex-armature 1e-3]
    python scripts/solver_experiments.py quick --iterations 2 --ls-iterations 4 [--flex-armature 1e-3] --out DIR
    segwalk compare results/quick DIR      # against the shipped quick sweep

contact-cap: 4 trials (flat, rough, hill, stairs; seed 7) per cap; which trials hit the cap and how
far each trial's segment positions end from the first cap's. divergence: 64 rough trials (seed 3);
how many diverge, and the joints with the largest speed at each diverged trial's last good state.
quick: sweeps/quick.toml with the given solver settings (and compliant-hinge armature), written to
DIR for ``segwalk compare``. Run with ``XLA_FLAGS=--xla_cpu_max_isa=AVX`` for the engine's CPU math.
"""

from __future__ import annotations

import argparse
import functools
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _armature(value: float | None) -> dict:
    """PhysicsConfig / [physics] keyword for the compliant-hinge armature (none: the shipped one)."""
    return {} if value is None else {"flex_armature": value}


def contact_cap(args) -> None:
    from segwalk_mjx.control.params import ControllerParams
    from segwalk_mjx.model.builder import PhysicsConfig, RobotConfig
    from segwalk_mjx.sim.config import SimConfig
    from segwalk_mjx.sim.rollout import trial_keys
    from segwalk_mjx.sim.simulator import Simulator
    from segwalk_mjx.terrain.kinds import TERRAIN_CODES

    terrains = ["flat", "rough", "hill", "stairs"]
    codes = np.array([TERRAIN_CODES[t] for t in terrains], np.int32)
    keys = trial_keys(7, np.arange(len(codes)))
    runs = {}
    for cap in args.caps:
        robot = RobotConfig(n_segments=args.segments, physics=PhysicsConfig(contact_cap=cap))
        sim = Simulator(SimConfig(robot=robot, duration=args.seconds), batch_block=len(codes))
        runs[cap] = out = sim.rollout(keys, ControllerParams(), codes)
        hit = out.get("contact_cap_hit", np.zeros(len(codes), bool))
        print(f"cap {cap}: hit {dict(zip(terrains, hit.tolist(), strict=True))}, diverged {int(out['diverged'].sum())}")
    first = runs[args.caps[0]]["seg_pos"]
    for cap in args.caps[1:]:
        end = np.abs(runs[cap]["seg_pos"] - first).max(axis=(2, 3))[:, -1]
        print(f"cap {cap} vs {args.caps[0]}: max |segment position difference| at the end, m: "
              f"{dict(zip(terrains, end.round(4).tolist(), strict=True))}")  # fmt: skip


def divergence(args) -> None:
    import jax
    import jax.numpy as jnp

    from segwalk_mjx.control.params import ControllerParams
    from segwalk_mjx.model.builder import PhysicsConfig, RobotConfig, build_model
    from segwalk_mjx.sim.config import SimConfig
    from segwalk_mjx.sim.quiet_mjx import mjx
    from segwalk_mjx.sim.rollout import simulate, trial_keys
    from segwalk_mjx.terrain.kinds import TERRAIN_CODES

    physics = PhysicsConfig(
        iterations=args.iterations, ls_iterations=args.ls_iterations, **_armature(args.flex_armature)
    )
    cfg = SimConfig(robot=RobotConfig(n_segments=args.segments, physics=physics), duration=args.seconds)
    model = build_model(cfg.robot)
    b = args.trials
    keys = trial_keys(3, np.arange(b))
    codes = jnp.full(b, TERRAIN_CODES["rough"], jnp.int32)
    params = ControllerParams(*[jnp.full(b, v, jnp.float32) for v in ControllerParams()])
    _, final = jax.jit(functools.partial(simulate, cfg))(mjx.put_model(model), keys, params, codes, jnp.zeros(b, bool))
    diverged = np.asarray(final.diverged)
    solver = f"iterations {args.iterations} / {args.ls_iterations}"
    print(f"{solver}: {int(diverged.sum())} of {b} diverged in {args.seconds} s")
    speed = np.abs(np.asarray(final.data.qvel))
    names = [model.joint(model.dof_jntid[i]).name for i in range(model.nv)]
    for t in np.flatnonzero(diverged)[:5]:
        top = np.argsort(-speed[t])[:4]
        fastest = [(names[i], round(float(speed[t, i]), 1)) for i in top]
        print(f"  trial {t}: fastest dofs at the last good state {fastest}")


def quick(args) -> None:
    from segwalk_mjx.sweep.config import sweep_from_dict
    from segwalk_mjx.sweep.engine import run_sweep

    data = tomllib.loads((ROOT / "sweeps" / "quick.toml").read_text())
    data["physics"].update(
        iterations=args.iterations, ls_iterations=args.ls_iterations, **_armature(args.flex_armature)
    )
    sweep = sweep_from_dict(data, name_default="quick", source="sweeps/quick.toml")
    res = run_sweep(sweep, args.out, progress=False, log=lambda msg: None)
    print(f"{args.out}: {res['trials']} trials, {res['diverged']} diverged, {res['fell']} fell")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    c = sub.add_parser("contact-cap")
    c.add_argument("--segments", type=int, default=3)
    c.add_argument("--seconds", type=float, default=2.0)
    c.add_argument("--caps", type=int, nargs="+", default=[0, 12, 24])
    for name in ("divergence", "quick"):
        q = sub.add_parser(name)
        q.add_argument("--iterations", type=int, default=4)
        q.add_argument("--ls-iterations", type=int, default=8)
        q.add_argument("--flex-armature", type=float, help="kg m^2 (physics.flex_armature; shipped 1e-4)")
        if name == "divergence":
            q.add_argument("--segments", type=int, default=3)
            q.add_argument("--trials", type=int, default=64)
            q.add_argument("--seconds", type=float, default=1.0)
        else:
            q.add_argument("--out", required=True)
    args = p.parse_args(argv)
    {"contact-cap": contact_cap, "divergence": divergence, "quick": quick}[args.what](args)


if __name__ == "__main__":
    main()

"""CPU MuJoCo + reference-FSM experiments quoted in docs/CONTROLLER.md and docs/BENCHMARKS.md.

    python scripts/cpu_reference_experiments.py head-delay [--segments 3] [--trials 8]
    python scripts/cpu_reference_experiments.py iterations [--segments 3] [--trials 8]
    python scripts/cpu_reference_experiments.py roughness [--segments 3] [--trials 8]
    python scripts/cpu_reference_experiments.py stairs-levers [--segments 3] [--trials 4]
    python scripts/cpu_reference_experiments.py hill-turn [--segments 3] [--trials 4]
    python scripts/cpu_reference_experiments.py traversals [--segments 8] [--trials 4]

Both start every trial from the same random initial phases as the MJX engine
(``Simulator.initial_states``) and step CPU MuJoCo with the plain-Python controller, which is the
fastest way to explore on a CPU. Printed numbers are per-trial lists or medians.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np  # noqa: E402

from segwalk_mjx.control.params import ControllerParams  # noqa: E402
from segwalk_mjx.metrics import fit_phaser_from_obs, summarize_batch  # noqa: E402
from segwalk_mjx.model import dims  # noqa: E402
from segwalk_mjx.model.builder import PhysicsConfig, RobotConfig  # noqa: E402
from segwalk_mjx.sim.cpu import CpuReferenceRunner  # noqa: E402
from segwalk_mjx.sim.rollout import SimConfig, trial_keys  # noqa: E402
from segwalk_mjx.sim.simulator import Simulator
from segwalk_mjx.terrain.generators import TERRAIN_CODES  # noqa: E402


def run_trials(cfg: SimConfig, terrain: str, n_trials: int, params: ControllerParams, seed=0) -> dict:
    """Batch-shaped observations of ``n_trials`` CPU reference trials from the engine's initial states."""
    sim = Simulator(cfg)
    codes = np.full(n_trials, TERRAIN_CODES[terrain])
    keys = trial_keys(seed, np.arange(n_trials))
    st = sim.initial_states(keys, params, codes)
    heights = np.asarray(sim.terrain(keys, codes, params))
    runner = CpuReferenceRunner(cfg)
    gravity = 0.0 if terrain == "floating" else -dims.GRAVITY
    obs = []
    for b in range(n_trials):
        fsm_codes = tuple(
            np.asarray(x[b]) for x in (st.ctrl.yaw_code, st.ctrl.yaw_steps, st.ctrl.leg_code, st.ctrl.stance_target)
        )
        obs.append(runner.run(np.asarray(st.data.qpos[b], np.float64), fsm_codes, params, heights[b], gravity))
    batch = {k: np.stack([o[k] for o in obs]) for k in obs[0] if k not in ("time", "diverged")}
    batch["time"] = obs[0]["time"]
    batch["diverged"] = np.array([o["diverged"] for o in obs])
    return batch


def neighbour_yaw_correlation(batch, last=100) -> np.ndarray:
    """(B,) mean correlation of neighbouring segments' yaw over the last samples (-1 = anti-phase)."""
    y = batch["yaw"][:, -last:]
    n = y.shape[-1]
    return np.array([np.mean([np.corrcoef(t[:, i], t[:, i + 1])[0, 1] for i in range(n - 1)]) for t in y])


def heading_change(batch) -> np.ndarray:
    v = batch["seg_pos"][:, :, 0] - batch["seg_pos"][:, :, -1]
    h = np.unwrap(np.arctan2(v[..., 1], v[..., 0]), axis=1)
    return np.abs(h[:, -1] - h[:, 0])


def head_delay(args):
    cfg = SimConfig(robot=RobotConfig(args.segments), duration=15.0)
    for delay in (0.0, 0.1, 0.2):
        b = run_trials(cfg, "flat", args.trials, ControllerParams(head_sync_delay=delay))
        print(
            f"head_sync_delay {delay:.1f} s: neighbour yaw corr {neighbour_yaw_correlation(b).round(2)} "
            f"|heading change| {heading_change(b).round(2)} rad"
        )


def iterations(args):
    phaser = None
    for it, ls in ((4, 8), (2, 4), (1, 4)):
        robot = RobotConfig(args.segments, physics=PhysicsConfig(iterations=it, ls_iterations=ls))
        b = run_trials(SimConfig(robot=robot, duration=20.0), "flat", args.trials, ControllerParams())
        if phaser is None:
            phaser = fit_phaser_from_obs([b], transient_s=2.0)
        s = summarize_batch(
            b,
            phaser,
            nominal_height=dims.unloaded_height(dims.NOMINAL_STANCE_ROLL),
            body_length=args.segments * dims.SEGMENT_SPACING,
        )

        def med(k, s=s):
            return f"{np.nanmedian(s[k]):.3f}"

        print(
            f"iterations {it} / ls {ls}: speed {med('speed_mps')} m/s, period {med('period_s')} s, "
            f"steady error {med('steady_error_mean_rad')} rad, fell {int(s['fell'].sum())}/{args.trials}"
        )


def roughness(args):
    phaser = None
    cfg = SimConfig(robot=RobotConfig(args.segments), duration=20.0)
    for z in (0.05, 0.1, 0.2, 0.3):
        b = run_trials(cfg, "rough", args.trials, ControllerParams(rough_z_scale=z))
        if phaser is None:
            phaser = fit_phaser_from_obs([b], transient_s=2.0)
        s = summarize_batch(
            b,
            phaser,
            nominal_height=dims.unloaded_height(dims.NOMINAL_STANCE_ROLL),
            body_length=args.segments * dims.SEGMENT_SPACING,
        )
        print(
            f"rough_z_scale {z:.2f} m: fell {int(s['fell'].sum())}/{args.trials}, locked "
            f"{int(np.isfinite(s['lock_time_periods']).sum())}/{args.trials}, "
            f"median speed {np.nanmedian(s['speed_mps']):.3f} m/s"
        )


def stairs_levers(args):
    """Hexapod on the stairs (25 s, seed 1) under the levers quoted in docs/results/README.md."""
    from segwalk_mjx.metrics.body_frame import posture

    base = RobotConfig(args.segments)
    variants = [
        ("Table I", base, ControllerParams()),
        ("T_rise = T_fall = 0.3 s", base, ControllerParams(t_rise=0.3, t_fall=0.3)),
        ("backbone 2.4 N m/rad", base, ControllerParams(backbone_stiffness=2.4)),
        ("delta_phi = 0.2 rad", base, ControllerParams(delta_phi=0.2)),
        ("hip half-width 0.0402 m", base, ControllerParams()),
    ]
    for name, robot, params in variants:
        saved = dims.HIP_HALF_WIDTH
        if name.startswith("hip"):
            dims.HIP_HALF_WIDTH = 0.0402  # the builder reads it at build time
        try:
            b = run_trials(SimConfig(robot=robot, duration=25.0), "stairs", args.trials, params, seed=1)
        finally:
            dims.HIP_HALF_WIDTH = saved
        fell = []
        for i in range(args.trials):
            f = posture(b["seg_pos"][i], b["seg_zaxis"][i], b["ground_z"][i])
            fell.append(bool(np.any((f["height"] < 0.05) | (np.abs(f["pitch"]) > 1.0) | (np.abs(f["roll"]) > 1.0))))
        drift = np.abs(b["seg_pos"][:, :, :, 1].mean(-1)).max(axis=1)
        print(f"{name}: fell {sum(fell)}/{args.trials}, max sideways drift {drift.round(2).tolist()} m")


def hill_turn(args):
    """Hexapod on the hill (30 s, seed 2): does the turn away from the fall line depend on grip?

    Prints per trial the heading (deg, 2 s mean) on the level run-up (at 4 s) and on the uphill
    (when the centroid first passes x = 1.0 m, where the slope is steepest), and whether it fell.
    """
    from segwalk_mjx.metrics.body_frame import posture

    base = RobotConfig(args.segments)
    variants = [
        ("friction 0.8", base, ControllerParams(foot_friction=0.8)),
        ("friction 1.0 (ours)", base, ControllerParams()),
        ("friction 1.5", base, ControllerParams(foot_friction=1.5)),
        ("T_rise = T_fall = 0.3 s", base, ControllerParams(t_rise=0.3, t_fall=0.3)),
    ]
    for name, robot, params in variants:
        b = run_trials(SimConfig(robot=robot, duration=30.0), "hill", args.trials, params, seed=2)
        t = b["time"]
        k = max(1, int(round(2.0 / (t[1] - t[0]))))
        rows = []
        for i in range(args.trials):
            axis = b["seg_pos"][i, :, 0] - b["seg_pos"][i, :, -1]
            head = np.convolve(np.degrees(np.unwrap(np.arctan2(axis[:, 1], axis[:, 0]))), np.ones(k) / k, "same")
            x = b["seg_pos"][i, :, :, 0].mean(-1)
            up = int(np.argmax(x > 1.0)) if np.any(x > 1.0) else len(t) - 1
            f = posture(b["seg_pos"][i], b["seg_zaxis"][i], b["ground_z"][i])
            fell = bool(np.any((f["height"] < 0.05) | (np.abs(f["roll"]) > 1.0)))
            rows.append(f"{head[np.argmin(abs(t - 4.0))]:+.0f}/{head[up]:+.0f}{' fell' if fell else ''}")
        print(f"{name}: heading at 4 s / on the uphill, deg: {', '.join(rows)}")


def traversals(args):
    """Whole hill (45 s) and stairs (70 s) traversals with Table I, seed 5: fell? crossed?"""
    from segwalk_mjx.metrics.body_frame import posture
    from segwalk_mjx.metrics.locomotion import fell as fell_test
    from segwalk_mjx.terrain.generators import feature_end

    for terrain, duration in (("hill", 45.0), ("stairs", 70.0)):
        b = run_trials(
            SimConfig(robot=RobotConfig(args.segments), duration=duration),
            terrain,
            args.trials,
            ControllerParams(),
            seed=5,
        )
        rows = []
        for i in range(args.trials):
            f = posture(b["seg_pos"][i], b["seg_zaxis"][i], b["ground_z"][i])
            # the engine's fall test (a low body for a while, or a large tilt), not a one-sample check
            fell = bool(
                fell_test(f["height"], f["pitch"], f["roll"], b["time"], dims.unloaded_height(dims.NOMINAL_STANCE_ROLL))
            )
            x_end = float(b["seg_pos"][i, -1, :, 0].mean())
            rows.append(
                f"{'fell' if fell else 'up'} x_end {x_end:.2f} m{' crossed' if x_end > feature_end(terrain) else ''}"
            )
        print(f"{args.segments} segments, {terrain} ({duration:g} s): {'; '.join(rows)}")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "experiment", choices=("head-delay", "iterations", "roughness", "stairs-levers", "hill-turn", "traversals")
    )
    p.add_argument("--segments", type=int, default=3)
    p.add_argument("--trials", type=int, default=8)
    args = p.parse_args()
    experiments = {"head-delay": head_delay, "iterations": iterations, "roughness": roughness}
    experiments["stairs-levers"] = stairs_levers
    experiments["hill-turn"] = hill_turn
    experiments["traversals"] = traversals
    experiments[args.experiment](args)


if __name__ == "__main__":
    main()

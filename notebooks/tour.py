# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # A tour of `segwalk_mjx`
#
# This notebook walks through the pieces of the project on a small example that runs on a CPU
# in about a minute:
#
# 1. build the N-segment robot (Z-(XX) segments, compliant legs) as a MuJoCo model;
# 2. simulate a batch of trials from random initial phases of the finite-state-machine
#    controller with the batched MJX rollout (`Simulator`);
# 3. estimate each segment's phase with the Phaser method and measure how fast the even/odd
#    phase difference converges to anti-phase (the paper's synchronisation result);
# 4. summarise the trials (speed, lock time, posture) and plot one of them as in the paper's
#    terrain figures.
#
# Sweeps of thousands of trials use the same pieces through `segwalk run SWEEP.toml --out DIR`
# and `segwalk report DIR` (see `sweep_analysis.py`).
#
# Settings come from environment variables so the tests can run this notebook quickly:
# `SEGWALK_TOUR_SECONDS` (simulated seconds, default 12), `SEGWALK_TOUR_TRIALS` (batch size,
# default 4), `SEGWALK_TOUR_SEGMENTS` (default 3), `SEGWALK_TOUR_TERRAIN` (default flat).

# %%
import os
import time

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from segwalk_mjx.control.params import ControllerParams
from segwalk_mjx.metrics import (
    even_odd_phase_difference,
    fit_phaser_from_obs,
    phase_error,
    segment_signals,
    summarize_batch,
)
from segwalk_mjx.model import dims
from segwalk_mjx.model.builder import RobotConfig, build_model
from segwalk_mjx.report import figures
from segwalk_mjx.sim.rollout import SimConfig, trial_keys
from segwalk_mjx.sim.simulator import Simulator
from segwalk_mjx.sweep.runtime import Runtime, configure_runtime
from segwalk_mjx.terrain.generators import TERRAIN_CODES

# As `segwalk run` does, before any JAX computation: the persistent compilation cache
# ($SEGWALK_CACHE_DIR or ~/.cache/segwalk_mjx/jax, so a second run skips the compile) and
# chunk-size independent CPU math. JAX_PLATFORMS=cpu forces the CPU on a GPU machine.
runtime = configure_runtime(Runtime())
print("JAX platform:", runtime["platform"], "| compilation cache:", runtime["cache_dir"])

SECONDS = float(os.environ.get("SEGWALK_TOUR_SECONDS", "12"))
TRIALS = int(os.environ.get("SEGWALK_TOUR_TRIALS", "4"))
SEGMENTS = int(os.environ.get("SEGWALK_TOUR_SEGMENTS", "3"))
TERRAIN = os.environ.get("SEGWALK_TOUR_TERRAIN", "flat")
SEED = 0
print(f"{SEGMENTS} segments, {TRIALS} trials of {SECONDS:g} s on {TERRAIN} terrain")

# %% [markdown]
# ## 1. The robot
#
# `RobotConfig` fixes the static structure (segment count, solver settings, terrain grid); a new
# value is a new compiled model. Each segment has one backbone yaw motor and two leg roll motors,
# and each leg is three rigid pieces joined by two compliant hinges whose stiffness is derived
# from the paper's design rule (standing on 3 legs at 45 degrees roll sinks the body by 10%).

# %%
robot = RobotConfig(SEGMENTS)
model = build_model(robot)
print(
    f"bodies {model.nbody}, joints {model.njnt}, actuators {model.nu} (3 per segment), "
    f"dofs {model.nv}, timestep {model.opt.timestep} s"
)
print(
    f"leg hinge stiffness {robot.leg_stiffness:.3g} N m/rad; segment spacing {dims.SEGMENT_SPACING} m; "
    f"free joint on segment {robot.root_segment}"
)

# %% [markdown]
# ## 2. A batch of trials
#
# `Simulator` compiles one rollout per robot shape and batch size (about 25-50 s on a CPU, once;
# the persistent cache keeps it for the next run); each call then
# runs a batch of trials with per-trial random keys, controller parameters and terrain. Trial `i`
# draws its terrain, initial FSM phases and pose from `fold_in(key(seed), i)`.

# %%
sim = Simulator(SimConfig(robot=robot, duration=SECONDS, obs_every=20))
keys = trial_keys(SEED, np.arange(TRIALS))
codes = np.full(TRIALS, TERRAIN_CODES[TERRAIN])
t0 = time.time()
obs = sim.rollout(keys, ControllerParams(), codes)  # Table I defaults for every trial
print(f"compiled and simulated in {time.time() - t0:.1f} s")
for key, value in obs.items():
    print(f"  {key:16s} {str(value.shape):18s} {value.dtype}")

# %% [markdown]
# The observation dict has a leading trial axis: segment positions and z-axes, foot positions,
# yaw and roll motor angles, foot contacts, the FSM states, the terrain height under the body,
# and a divergence flag (MJX gives no warning when a trial blows up; the rollout freezes and
# flags it).

# %% [markdown]
# ## 3. Phases and synchronisation
#
# Each segment's 7-D signal (x and z of both feet in the body frame, yaw, both rolls) goes into
# one Phaser trained on all segments of all trials, so phases are comparable across segments.
# The even/odd phase difference `arg(sum_even e^{i phi} / sum_odd e^{i phi})` should settle at pi
# (alternating tripod for 3 segments); its distance from pi is the phase error.

# %%
phaser = fit_phaser_from_obs([obs])
signals = segment_signals(obs)  # (B, N, 7, T)
b, n = signals.shape[:2]
phases = phaser.phase_batch(signals.reshape(b * n, 7, -1), backend="numpy").reshape(b, n, -1)
difference = even_odd_phase_difference(phases)  # (B, T)
error = phase_error(difference)
summary = summarize_batch(
    obs,
    phaser,
    nominal_height=dims.unloaded_height(dims.NOMINAL_STANCE_ROLL),
    body_length=SEGMENTS * dims.SEGMENT_SPACING,
    transient_s=min(2.0, SECONDS / 3),
    phase_backend="numpy",
)
period = summary["period_s"]
print("gait period (s):", np.round(period, 3))

# %%
fig, ax = plt.subplots(figsize=(6, 3.5))
time_s = obs["time"]
for i in range(b):
    p = period[i] if np.isfinite(period[i]) else np.nanmedian(period)
    ax.plot(time_s / p, error[i], lw=1, label=f"trial {i}")
ax.axhline(0.3, color="k", ls=":", lw=0.8, label="lock threshold")
ax.set_xlabel("time (gait periods)")
ax.set_ylabel("phase error |diff - pi| (rad)")
ax.set_ylim(0, np.pi)
ax.set_title(f"{SEGMENTS} segments on {TERRAIN}: phase error from random initial phases")
ax.legend(fontsize=7)
plt.show()

# %% [markdown]
# ## 4. Per-trial summary
#
# `summarize_batch` turns each trial into one row: speed, period, lock time (first time after
# which the error stays below 0.3 rad for the rest of the record, at least 3 periods; NaN if that
# never happens, e.g. in a record shorter than 3 periods), steady-state error, body height, pitch
# and roll statistics, foot slip, and the fall and divergence flags. A sweep writes exactly these
# rows to `trials.parquet`.

# %%
table = pd.DataFrame(summary)
table[
    [
        "speed_mps",
        "period_s",
        "lock_time_periods",
        "steady_error_mean_rad",
        "height_mean_m",
        "pitch_maxabs_rad",
        "roll_maxabs_rad",
        "fell",
        "diverged",
    ]
].round(3)

# %% [markdown]
# ## 5. One trial as in the paper's terrain figures
#
# `segwalk_mjx.report.figures` draws the report's figures from plain data; `trial_view` derives
# the body frame O_G, posture and phase difference of one trial.

# %%
one = {key: (value if key == "time" else value[0]) for key, value in obs.items()}
one.update(trial_id=0, terrain=TERRAIN)
view = figures.trial_view(one, phaser, period=float(period[0]), transient_s=min(2.0, SECONDS / 3))
fig = figures.terrain_panels_figure(SEGMENTS, {TERRAIN: view})
fig.set_size_inches(4.5, 12)
fig  # noqa: B018 (displayed by the notebook)

# %% [markdown]
# ## Where next
#
# * `segwalk run sweeps/quick.toml --out results/quick` runs 16 trials of 20 s (a few minutes on
#   2 CPU cores); `sweeps/paper.toml` is the paper's experiment with 1000 trials per case.
# * `segwalk report results/quick` writes the figures and `report.md`.
# * `notebooks/sweep_analysis.py` explores a results directory interactively.

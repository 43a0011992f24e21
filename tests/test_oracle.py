"""End-to-end oracle: the MJX engine against CPU MuJoCo (float64) + the plain-Python controller.

Both paths start from the engine's initial states (``Simulator.initial_states``) and are observed at
every physics step. What agreement to expect was measured (16 trials, 3 segments, seeds 11-12):

- Free flight (the drop before the first foot touches): float32 round-off only, at most 6e-7
  rad / m. Bound: 1e-5.
- At the first contact MJX and CPU MuJoCo find the same contacts (points and depths) but their
  constraint solves differ by about 0.3% in qacc (float32; raising solver iterations changes
  nothing), and contact dynamics amplify that: the first contact *timing* difference (a foot flag
  or a threshold comparison flipping in one path a step earlier) came 11-68 steps after the first
  touchdown, the lagging path followed within 1-10 steps. Until then the FSM codes were identical
  at every step (1-30 transitions per trial); from then on the paths are two chaotic
  realisations (CPU MuJoCo started 1e-7 away from itself drifts apart the same way, only later).
- Gait statistics of trials that stay up: per-trial speed within 5.7% (MJX about 3% faster on
  flat, all 8 trials), period within 1.2%, flat lock time within 0.05 periods. Bounds: 10%, 3%,
  0.25 periods. On rough ground both paths locked every trial that stayed up, but lock times
  differed by up to 1.1 periods (the error hovers near the threshold there, and the paths are
  different realisations by then): only "locked or not" is compared. Rough trials fall (also
  through the heightfield) in either path at random; those are left out of the statistics.
- Replaying each path's own sensor record through the reference controller, step by step,
  reproduces its FSM codes over the whole trial. The only exception is a fall that goes on over a
  touch with force in (0, 0.5 N] (the record flags force > 0): 0-1 of about 200 falls per path
  (CPU at most 5 of 1,276 in 32 runs). Bound: 5% of falls.

The checks must be able to fail: ``test_oracle_catches_broken_glue`` breaks the CPU side the way
the engine's glue could break (actuator order, contact threshold, contact sensors, a delay) and
expects the comparison or the replay to flag it. Contact thresholds from 1e-4 N to 2 N gave
bit-identical FSM traces (the touch force jumps past 2 N in the first contact step), so a wrong
threshold only matters, and is only looked for, well above that: the robot's weight.
"""

from __future__ import annotations

import dataclasses
import types

import numpy as np
import pytest

from segwalk_mjx.control.params import ControllerParams
from segwalk_mjx.control.reference import FALL, STAND, codes_of, controller_from_codes, leg_code
from segwalk_mjx.metrics import fit_phaser_from_obs, summarize_batch
from segwalk_mjx.model import dims
from segwalk_mjx.model.builder import RobotConfig
from segwalk_mjx.sim.cpu import CpuReferenceRunner
from segwalk_mjx.sim.rollout import SimConfig, trial_keys
from segwalk_mjx.sim.simulator import Simulator
from segwalk_mjx.terrain.generators import TERRAIN_CODES

TERRAINS = ("flat",) * 3 + ("rough",) * 3
SEED = 11
DURATION_S = 10.0  # about 5.6 gait periods: lock (<= 2.1 periods measured) plus the 3-period hold
STATS_EVERY = 20  # physics steps per sample for the gait statistics (the sweeps' 25 Hz)
FREE_FLIGHT_TOL = 1e-5  # rad and m, before the first touchdown
FOLLOW_S = 0.05  # s, the lagging path must repeat the first sensor flip within this
SPEED_RTOL, PERIOD_RTOL, LOCK_ATOL = 0.10, 0.03, 0.25  # relative, relative, periods
AMBIGUOUS_SHARE = 0.05  # falls that may go on over a touch with force <= threshold (measured <= 0.5%)
NEGATIVE_S = 2.0  # s simulated per trial in the negative checks (divergence shows within 1 s)
OBS_KEYS = ("seg_pos", "seg_zaxis", "foot_pos", "yaw", "roll", "contact", "yaw_code", "leg_code", "ground_z")


@pytest.fixture(scope="module")
def oracle():
    """Both paths from the same initial states; per-trial observation dicts at every physics step."""
    cfg = SimConfig(robot=RobotConfig(3), duration=DURATION_S, obs_every=1)
    params = ControllerParams()
    sim = Simulator(cfg)
    codes = np.array([TERRAIN_CODES[t] for t in TERRAINS])
    keys = trial_keys(SEED, np.arange(len(TERRAINS)))
    engine = sim.rollout(keys, params, codes)
    st = sim.initial_states(keys, params, codes)
    heights = np.asarray(sim.terrain(keys, codes, params))
    inits = [
        types.SimpleNamespace(
            qpos=np.asarray(st.data.qpos[b], np.float64),
            codes=tuple(np.asarray(x[b]) for x in st.ctrl),  # yaw_code, yaw_steps, leg_code, stance_target
            heights=heights[b],
        )
        for b in range(len(TERRAINS))
    ]
    runner = CpuReferenceRunner(cfg)
    cpu = [_run_cpu(runner, init, params) for init in inits]
    mjx = [{k: engine[k][b] for k in OBS_KEYS} for b in range(len(TERRAINS))]
    assert not engine["diverged"].any()
    return types.SimpleNamespace(cfg=cfg, params=params, sim=sim, inits=inits, mjx=mjx, cpu=cpu, engine=engine)


def _run_cpu(runner, init, params, n_samples=None):
    return runner.run(init.qpos, init.codes, params, init.heights, -dims.GRAVITY, n_samples=n_samples)


# ---- the comparison ---------------------------------------------------------------------------
def _fsm_codes(obs) -> np.ndarray:
    """(T, 3N) every FSM's code per sample: yaw FSMs, then legs."""
    t = len(obs["yaw_code"])
    return np.concatenate([obs["yaw_code"].reshape(t, -1), obs["leg_code"].reshape(t, -1)], axis=1).astype(int)


def _sensor_signature(obs, p) -> np.ndarray:
    """(T, K) bool: the foot contact flags and every threshold comparison the controller makes."""
    t = len(obs["yaw"])
    yaw, roll = obs["yaw"], obs["roll"].reshape(t, -1)
    return np.concatenate(
        [
            obs["contact"].reshape(t, -1),
            yaw >= p.psi_thres,
            -yaw >= p.psi_thres,
            roll > p.phi_up_thres,
            roll <= p.phi_down + p.fall_reach_tol,
        ],
        axis=1,
    )


def _first(mask) -> int:
    """Index of the first True, or len(mask) when none."""
    mask = np.asarray(mask)
    return int(np.argmax(mask)) if mask.any() else len(mask)


def divergence(a: dict, b: dict, p, dt: float) -> dict:
    """Where two runs of one trial part, and whether the first parting is a contact-timing difference."""
    sa, sb = _sensor_signature(a, p), _sensor_signature(b, p)
    fa, fb = _fsm_codes(a), _fsm_codes(b)
    n = len(fa)
    touch = _first(a["contact"].reshape(n, -1).any(1) | b["contact"].reshape(n, -1).any(1))
    free = slice(0, touch)
    free_dev = max(np.abs(a[k][free] - b[k][free]).max(initial=0.0) for k in ("yaw", "roll", "seg_pos", "foot_pos"))
    k_sense = _first((sa != sb).any(1))
    k_fsm = _first((fa != fb).any(1))
    # The first sensor difference is a timing difference if the lagging run flips the same way soon.
    lag = 0
    if 0 < k_sense < n:
        for j in np.flatnonzero(sa[k_sense] != sb[k_sense]):
            before = sa[k_sense - 1, j]
            lagging = sb if sa[k_sense, j] != before else sa
            flips = np.flatnonzero(lagging[k_sense:, j] != before)
            lag = max(lag, int(flips[0]) if flips.size else n)
    transitions = int((fa[1:k_fsm] != fa[: k_fsm - 1]).sum()) if k_fsm > 1 else 0
    problems = []
    if touch < 1:
        problems.append("no free flight before the first contact")
    if free_dev > FREE_FLIGHT_TOL:
        problems.append(f"free flight differs by {free_dev:.2g}")
    if k_sense <= touch:
        problems.append(f"sensors differ at sample {k_sense}, at or before the first touchdown ({touch})")
    if k_fsm <= k_sense:
        problems.append(f"FSM codes differ at sample {k_fsm}, sensors agree until {k_sense}")
    if lag > round(FOLLOW_S / dt):
        problems.append(f"first sensor flip at {k_sense} not repeated by the other run within {FOLLOW_S} s")
    return dict(
        touch=touch,
        free_dev=free_dev,
        k_sense=k_sense,
        k_fsm=k_fsm,
        lag=lag,
        transitions=transitions,
        problems=problems,
    )


def _report(results) -> str:
    return "; ".join(f"trial {b}: {', '.join(r['problems'])}" for b, r in enumerate(results) if r["problems"])


# ---- tests ------------------------------------------------------------------------------------
def test_fsm_sequences_identical_until_the_first_contact_timing_difference(oracle):
    dt = oracle.cfg.dt
    results = [divergence(m, c, oracle.params, dt) for m, c in zip(oracle.mjx, oracle.cpu, strict=True)]
    print(
        "touch, first sensor difference, first FSM difference, lag, transitions checked:",
        [(r["touch"], r["k_sense"], r["k_fsm"], r["lag"], r["transitions"]) for r in results],
    )
    assert not _report(results), _report(results)
    # not vacuous: FSM transitions were compared before the paths parted
    assert sum(r["transitions"] for r in results) >= len(results)


def _stat_obs(runs, dt):
    """Batch dict at the sweeps' sampling rate, for the gait statistics."""
    batch = {k: np.stack([r[k][STATS_EVERY - 1 :: STATS_EVERY] for r in runs]) for k in OBS_KEYS}
    batch["time"] = (np.arange(batch["yaw"].shape[1]) + 1) * STATS_EVERY * dt
    batch["diverged"] = np.zeros(len(runs), bool)
    return batch


def test_gait_statistics_match(oracle):
    dt = oracle.cfg.dt
    mjx, cpu = _stat_obs(oracle.mjx, dt), _stat_obs(oracle.cpu, dt)
    phaser = fit_phaser_from_obs([mjx, cpu], transient_s=2.0)  # one estimator for both paths
    kw = dict(
        nominal_height=dims.unloaded_height(dims.NOMINAL_STANCE_ROLL),
        body_length=3 * dims.SEGMENT_SPACING,
        phase_backend="numpy",
    )
    sm, sc = summarize_batch(mjx, phaser, **kw), summarize_batch(cpu, phaser, **kw)
    for k in ("speed_mps", "period_s", "lock_time_periods", "fell"):
        print(k, "mjx", np.round(sm[k].astype(float), 3), "cpu", np.round(sc[k].astype(float), 3))
    flat = np.array([t == "flat" for t in TERRAINS])
    up = ~(sm["fell"] | sc["fell"] | sm["diverged"] | sc["diverged"])  # falls are chaotic: compare the rest
    assert up[flat].sum() >= 2 and up[~flat].any(), f"too few trials stayed up in both paths: {up}"
    speed_err = np.abs(sm["speed_mps"] - sc["speed_mps"]) / np.abs(sc["speed_mps"])
    period_err = np.abs(sm["period_s"] - sc["period_s"]) / sc["period_s"]
    assert (speed_err[up] < SPEED_RTOL).all(), speed_err
    assert (period_err[up] < PERIOD_RTOL).all(), period_err
    lm, lc = sm["lock_time_periods"], sc["lock_time_periods"]
    assert (np.isfinite(lm) == np.isfinite(lc))[up].all(), (lm, lc)  # locked in one path iff in the other
    assert np.isfinite(lm[up & flat]).all() and (np.abs(lm - lc)[up & flat] < LOCK_ATOL).all(), (lm, lc)


def replay(obs, init, params, control_dt, index) -> dict:
    """Each control step of a run against one reference step from the run's previous state and sensors.

    Not limited by chaos: it holds over the whole trial. The one allowed difference is a falling
    leg whose foot touches with a force in (0, contact_threshold]: the record's contact flag
    (force > 0) says touch, the controller (force > threshold) rightly does not.
    """
    fall, stand = leg_code(FALL), leg_code(STAND)
    yc, lc = obs["yaw_code"].astype(int), obs["leg_code"].astype(int)
    prev_y, steps, prev_l = (np.asarray(x).astype(int) for x in init.codes[:3])
    yaw, roll = init.qpos[index.yaw_qpos], init.qpos[index.roll_qpos]
    contact = np.zeros_like(obs["contact"][0])  # the robot starts in the air
    ignored = np.zeros(prev_l.shape, bool)  # the current fall went on over a touching foot
    ambiguous = falls = 0
    for k in range(len(yc)):
        ref = controller_from_codes(prev_y, steps, prev_l, np.zeros(prev_l.shape), params, control_dt)
        ref.step(yaw, roll, contact)
        ry, _, rl, _ = (np.asarray(x) for x in codes_of(ref))
        odd = rl != lc[k]
        allowed = odd & (prev_l == fall) & (lc[k] == fall) & (rl == stand) & contact
        if (ry != yc[k]).any() or (odd & ~allowed).any():
            return dict(
                mismatch=f"step {k}: run yaw {yc[k]} legs {lc[k].tolist()}, reference yaw {ry} legs {rl.tolist()}",
                ambiguous=ambiguous,
                falls=falls,
            )
        ignored |= allowed
        ended = (prev_l == fall) & (lc[k] != fall)
        falls += int(ended.sum())
        ambiguous += int((ended & ignored).sum())
        ignored &= ~ended
        steps = np.where(yc[k] != prev_y, 0, steps + 1)
        prev_y, prev_l = yc[k], lc[k]
        yaw, roll, contact = obs["yaw"][k].astype(float), obs["roll"][k].astype(float), obs["contact"][k]
    falls += int(ignored.sum())  # falls still going on at the end
    ambiguous += int(ignored.sum())
    return dict(mismatch=None, ambiguous=ambiguous, falls=falls)


def _replay_problem(runs, inits, params, cfg, index) -> str:
    """'' when every run follows the reference rules and few touches are ambiguous."""
    results = [replay(o, i, params, cfg.control_dt, index) for o, i in zip(runs, inits, strict=True)]
    bad = [f"trial {b}: {r['mismatch']}" for b, r in enumerate(results) if r["mismatch"]]
    ambiguous, falls = sum(r["ambiguous"] for r in results), sum(r["falls"] for r in results)
    print(f"replay: {falls} falls, {ambiguous} of them went on over a touch (force <= threshold)")
    if ambiguous > AMBIGUOUS_SHARE * max(falls, 1):
        bad.append(f"{ambiguous} of {falls} falls went on over a touching foot")
    return "; ".join(bad)


def test_each_path_follows_the_reference_rules_over_the_whole_trial(oracle):
    cfg, index = oracle.cfg, oracle.sim.index
    p32 = ControllerParams(*[float(np.float32(v)) for v in oracle.params])  # what the device holds
    assert not _replay_problem(oracle.mjx, oracle.inits, p32, cfg, index)
    assert not _replay_problem(oracle.cpu, oracle.inits, oracle.params, cfg, index)


def _broken_runners(cfg, params):
    """CPU runners broken the way the engine's glue could be; each must be caught."""
    robot_weight = float(CpuReferenceRunner(cfg).model.body_mass.sum()) * dims.GRAVITY

    def runner(**index_changes):
        r = CpuReferenceRunner(cfg)
        r.index = dataclasses.replace(r.index, **{k: v(r.index) for k, v in index_changes.items()})
        return r

    def swap_yaw_left_roll(i):
        roll = i.roll_act.copy()
        roll[:, 0] = i.yaw_act
        return roll

    dt = cfg.control_dt
    return {
        "actuator order: yaw and left roll swapped": (
            runner(yaw_act=lambda i: i.roll_act[:, 0].copy(), roll_act=swap_yaw_left_roll),
            params,
        ),
        "contact threshold = the robot's weight": (runner(), params._replace(contact_threshold=robot_weight)),
        "touch sensors left/right swapped": (runner(touch_adr=lambda i: i.touch_adr[:, ::-1].copy()), params),
        "T_fall one control step short": (runner(), params._replace(t_fall=params.t_fall - dt)),
    }


@pytest.mark.parametrize("case", [0, 1, 2, 3], ids=["actuator_order", "contact_threshold", "touch_sensors", "t_fall"])
def test_oracle_catches_broken_glue(oracle, case):
    name, (runner, params) = list(_broken_runners(oracle.cfg, oracle.params).items())[case]
    n = round(NEGATIVE_S / oracle.cfg.sample_dt)
    cpu_runs = [_run_cpu(runner, init, params, n) for init in oracle.inits]
    results = [
        divergence({k: m[k][:n] for k in OBS_KEYS}, c, oracle.params, oracle.cfg.dt)
        for m, c in zip(oracle.mjx, cpu_runs, strict=True)
    ]
    caught = sum(bool(r["problems"]) for r in results)
    print(f"{name}: MJX and CPU part unexplained in {caught}/{len(results)} trials: {_report(results)}")
    rules = _replay_problem(cpu_runs, oracle.inits, oracle.params, oracle.cfg, runner.index)
    print(f"{name}: reference rules: {rules or 'followed'}")
    assert caught or rules, f"{name} went unnoticed"

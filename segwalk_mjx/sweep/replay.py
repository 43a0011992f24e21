"""One stored trial of a results directory, re-simulated exactly as the sweep ran it.

Exactly means: the sweep's own settings (``[robot]``, ``[sim]``, ``[physics]`` and the trial's
duration, from the manifest's stored sweep), the trial's parameters and terrain drawn as the
engine draws them (``Sweep.trial_params``, ``Sweep.terrain_codes``), the runtime the run recorded
(device kind, CPU math flags: ``recorded_runtime``) and the program the trial was computed by:
on CPU its sub-batch size (``runtime.batch_block``, a trial's numbers then do not depend on its
batch); with whole-chunk batches (GPU) its whole chunk, padded as the engine pads it.
``segwalk render`` uses this; ``--trajectory-out`` writes the time series without a video.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from segwalk_mjx.errors import SweepError, UserError
from segwalk_mjx.sweep.store import ResultsDir


@dataclasses.dataclass(frozen=True)
class StoredTrial:
    """What it takes to simulate one trial of a results directory again."""

    trial_id: int
    sweep: object  # the run's Sweep (segwalk_mjx.sweep.config.Sweep)
    manifest: dict
    chunk_ids: np.ndarray  # (k,) int64, the trials of its chunk, in the engine's order

    @property
    def case(self):
        return self.sweep.cases[int(self.sweep.case_of([self.trial_id])[0])]

    @property
    def batch_block(self) -> int | None:
        """Trials per sub-batch its run used (0: whole chunks; None: not recorded)."""
        blocks = (self.manifest.get("runtime") or {}).get("batch_block") or {}
        value = blocks.get(str(self.case.n_segments))
        return None if value is None else int(value)

    def sim_config(self, seconds: float | None = None, record_qpos: bool = True):
        """The trial's rollout settings, cut to ``seconds`` (None: the whole trial)."""
        cfg = self.sweep.sim_config(self.case.n_segments, self.case.duration_s)
        duration = cfg.duration if seconds is None else min(float(seconds), cfg.duration)
        return dataclasses.replace(cfg, duration=duration, record_qpos=record_qpos)


def stored_trial(results_dir, trial_id: int) -> StoredTrial:
    """The trial ``trial_id`` of ``results_dir``; UserError naming what is missing or wrong."""
    from segwalk_mjx.sweep.config import sweep_from_dict, sweep_hash

    store = ResultsDir(results_dir)
    if not store.path.is_dir():
        raise UserError(f"{results_dir}: not a directory; give a results directory of `segwalk run`")
    if not store.has_manifest():
        raise UserError(
            f"{results_dir}: no manifest.json, so the sweep's settings are unknown and the trial cannot be "
            "re-simulated exactly; give a results directory of `segwalk run`"
        )
    manifest = store.read_manifest()
    stored = manifest.get("sweep")
    if not isinstance(stored, dict) or sweep_hash(stored) != manifest.get("sweep_hash"):
        raise UserError(f"{store.manifest_path}: the stored sweep was modified (hash mismatch)")
    try:
        sweep = sweep_from_dict(stored, source=str(store.manifest_path))
    except SweepError as exc:
        raise UserError(
            [f"{store.manifest_path}: the stored sweep no longer validates: {m}" for m in exc.messages]
        ) from None
    if not 0 <= trial_id < sweep.n_trials:
        raise UserError(f"--trial {trial_id} not in {results_dir} (trial_id ranges 0..{sweep.n_trials - 1})")
    chunk = next(c for c in sweep.chunks() if trial_id in c.trial_ids)
    return StoredTrial(int(trial_id), sweep, manifest, np.asarray(chunk.trial_ids, np.int64))


def resimulate(trial: StoredTrial, seconds: float | None = None, record_qpos: bool = True):
    """(Simulator, observations of the trial, terrain heights (nrow, ncol) m).

    Observations: every rollout field of that one trial (``seg_pos`` (T, N, 3) m, ``yaw`` (T, N)
    rad, ...), ``time`` (T,) s, as ``Simulator.rollout`` returns them for a batch, row taken.
    Call ``configure_runtime(recorded_runtime(trial.manifest))`` first, before JAX starts.
    """
    from segwalk_mjx.control.params import PARAM_NAMES, ControllerParams
    from segwalk_mjx.sim.simulator import Simulator

    sweep = trial.sweep
    sim = Simulator(trial.sim_config(seconds, record_qpos), batch_block=trial.batch_block)
    if sim.batch_block:  # its sub-batch program: the trial alone computes as in any batch
        ids = np.array([trial.trial_id], np.int64)
    else:  # one program per chunk: the whole chunk, padded to chunk_size as the engine does
        ids = trial.chunk_ids
        ids = np.concatenate([ids, np.full(sweep.chunk_size - len(ids), ids[-1], np.int64)])
    values = sweep.trial_params(ids)
    params = ControllerParams(*[np.asarray(values[k], dtype=np.float32) for k in PARAM_NAMES])
    keys = sweep.trial_keys(ids)
    codes = sweep.terrain_codes(ids)
    out = sim.rollout(keys, params, codes)
    row = int(np.flatnonzero(ids == trial.trial_id)[0])
    obs = {k: (v if k == "time" else v[row]) for k, v in out.items()}
    heights = np.asarray(sim.terrain(keys, codes, params))[row]
    return sim, obs, heights

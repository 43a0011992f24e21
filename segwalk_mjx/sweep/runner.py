"""The chunk runner: simulating a group's chunks, calibrating each case's Phaser, writing rows.

:class:`_Run` owns one session's work in a results directory (see the ``engine`` docstring, steps
2-4): rollouts of whole chunks on one compiled simulator per group, the Phaser fit on a case's
calibration trials (``fit_phaser_arrays``, also used by ``ray_backend``), the summary rows and
kept time series of each chunk, and its ledger line. ``ray_backend.RayRun`` subclasses it.
"""

from __future__ import annotations

import functools
import sys
import time
import warnings

import numpy as np

from segwalk_mjx.control.params import PARAM_NAMES, ControllerParams
from segwalk_mjx.errors import ChunkError
from segwalk_mjx.model import dims
from segwalk_mjx.sweep.chunk_plan import CHUNKS_ON_DEVICE
from segwalk_mjx.sweep.config import Chunk, Sweep
from segwalk_mjx.sweep.runtime import group_simulator
from segwalk_mjx.sweep.store import ResultsDir, atomic_write_npz, phaser_arrays_failed, phaser_failure_arrays
from segwalk_mjx.sweep.terrain_edge import leave_mask, truncate_obs, walk_offs

NOMINAL_ROLL = dims.NOMINAL_STANCE_ROLL  # rad, stance roll of the nominal standing height used by the fall test


class _NaNPhaser:
    """Stands in for a Phaser that could not be fitted: every phase is NaN."""

    def phase_batch(self, x, **_):
        x = np.asarray(x)
        return np.full((x.shape[0], x.shape[-1]), np.nan)

    def phase(self, x, **_):
        return np.full(np.asarray(x).shape[-1], np.nan)


def _slice_obs(obs: dict, index) -> dict:
    """Per-trial or sub-batch view of a rollout dict (``time`` kept whole)."""
    out = {}
    for k, v in obs.items():
        out[k] = v if k == "time" else v[index]
    return out


def fit_phaser_arrays(trial_obs: list[dict], order: int) -> tuple[dict, object]:
    """(arrays to save, Phaser or None) of a case's calibration trials; a failed fit (too little
    data, degenerate signals, ...) gives the failure marker ``{failed, error}`` and None."""
    from segwalk_mjx.metrics.gait import fit_phaser_from_obs

    try:
        with warnings.catch_warnings():
            # NumPy's on the NaN frames of diverged calibration trials, and Phaser.fit's notes on
            # channels it switched off: the fit's outcome is in the Phaser file. Others pass.
            warnings.simplefilter("ignore", RuntimeWarning)
            phaser = fit_phaser_from_obs(trial_obs, order=order)
        return phaser.to_dict(), phaser
    except Exception as exc:
        return phaser_failure_arrays(f"{type(exc).__name__}: {exc}".splitlines()[0][:300]), None


# ---------------------------------------------------------------------------------------------
# The run.


class _Run:
    def __init__(
        self,
        sweep: Sweep,
        store: ResultsDir,
        manifest: dict,
        *,
        nan_trial_ids,
        progress,
        log,
        overlap=False,
        rerun=(),
        segments=None,
    ):
        self.sweep = sweep
        self.segments = None if segments is None else set(segments)  # run only these robots' chunks
        self.rerun = set(rerun)  # chunk ids to simulate again although their files check out
        self.overlap = overlap  # summarise/write chunk k in a worker thread while chunk k+1 simulates
        self._pool = None
        self._pending_finish = None
        self.collected_at: dict[int, float] = {}  # chunk id -> when its rollout was back on the host (s)
        self.store = store
        self.manifest = manifest
        self.nan_ids = np.asarray(sorted(set(int(i) for i in nan_trial_ids)), dtype=np.int64)
        self.progress = progress
        self.log = log
        self.warned: set[str] = set()
        self.phasers: dict[int, object] = {}  # case_id -> Phaser | None (failed)
        self.failed_cases: set[int] = set()
        self.session = len(manifest.get("sessions", [])) - 1
        self.bar = None
        m = sweep.metrics
        self.summary_options = dict(
            transient_s=m["transient_s"],
            lock_threshold_rad=m["lock_threshold_rad"],
            hold_periods=m["hold_periods"],
            steady_periods=m["steady_periods"],
            phase_backend=m["phase_backend"],
        )
        self.nominal_height = dims.unloaded_height(NOMINAL_ROLL)
        self.devices = None  # whole chunks go to these devices in turn (None: the default device)
        # Trials per sub-batch by segment count, as recorded for this session (see batch_blocks).
        self.batch_block = (manifest["sessions"][-1].get("batch_block") if manifest.get("sessions") else None) or {}
        n_dev = int(manifest["sessions"][-1].get("devices_used") or 1) if manifest.get("sessions") else 1
        if n_dev > 1:
            import jax

            # Whole chunks go to devices in turn: each chunk compiles and computes exactly as it
            # would on one device, so the table does not depend on the device count.
            self.devices = jax.devices()[:n_dev]

    def warn_once(self, key: str, msg: str):
        if key not in self.warned:
            self.warned.add(key)
            self.log(f"warning: {msg}")

    # ---- phasers ---------------------------------------------------------------------------
    def load_phaser(self, case_id: int) -> bool:
        """Load a saved phaser (or failure marker) into ``self.phasers``; False if none is
        saved or the saved one is damaged (it is then fitted again)."""
        if case_id in self.phasers:
            return True
        if self.store.check_phaser(case_id) is not None:
            return False
        saved = self.store.read_phaser(case_id)
        if saved.status == "failed":
            self.phasers[case_id] = None
            self.failed_cases.add(case_id)
            return True
        if saved.status != "ok":  # missing, or damaged after the check
            return False
        self.phasers[case_id] = saved.phaser
        return True

    def fit_phaser(self, case_id: int, trial_obs: list[dict]):
        arrays, phaser = fit_phaser_arrays(trial_obs, self.sweep.metrics["phaser_order"])
        self.save_phaser(case_id, arrays, phaser)

    def save_phaser(self, case_id: int, arrays: dict, phaser=None):
        """Write a fitted Phaser (or the failure marker) before any row uses it, then use it."""
        self.store.save_phaser_arrays(case_id, arrays)
        self.use_phaser(case_id, arrays, phaser)

    def use_phaser(self, case_id: int, arrays: dict, phaser=None):
        """Use the Phaser ``arrays`` (``fit_phaser_arrays`` output) for this case's rows."""
        from segwalk_mjx.metrics.phaser import Phaser

        if not phaser_arrays_failed(arrays):
            self.phasers[case_id] = phaser if phaser is not None else Phaser.from_dict(arrays)
            return
        self.phasers[case_id] = None
        self.failed_cases.add(case_id)
        self.warn_once(
            "phaser",
            f"Phaser fit failed for {self.sweep.cases[case_id].describe()} ({arrays['error']}); phase metrics of "
            "such cases are NaN (phase_ok = False). Reported once; see the manifest for the count.",
        )

    # ---- simulation --------------------------------------------------------------------------
    def simulate(self, sim, ids: np.ndarray) -> dict:
        """Rollout of the real trial ids ``ids`` padded to chunk_size; returns unpadded obs."""
        return self.collect(sim, self.launch(sim, ids, None), len(ids))

    def launch(self, sim, ids: np.ndarray, device):
        """Start the rollout of ``ids`` (padded to chunk_size on GPU) on ``device`` (None: default)."""
        real = len(ids)
        # Sub-batches (CPU) compile once for any length; the simulator pads to whole sub-batches.
        size = real if sim.batch_block else self.sweep.chunk_size
        padded = np.concatenate([ids, np.full(size - real, ids[-1], dtype=np.int64)])
        values = self.sweep.trial_params(padded)
        params = ControllerParams(*[np.asarray(values[k], dtype=np.float32) for k in PARAM_NAMES])
        codes = self.sweep.terrain_codes(padded)
        nan_mask = np.isin(padded, self.nan_ids)
        devices = None if device is None else [device]
        case = self.sweep.cases[int(ids[0]) // self.sweep.trials]  # a batch holds one group's trials
        n_samples = self.sweep.sim_config(case.n_segments, case.duration_s).n_samples
        keys = self.sweep.trial_keys(padded)
        return sim.launch(keys, params, codes, nan_mask=nan_mask, devices=devices, n_samples=n_samples)

    @staticmethod
    def collect(sim, launched, real: int) -> dict:
        out = sim.collect(launched)
        return {k: (v if k == "time" else np.asarray(v)[:real]) for k, v in out.items()}

    def terrain_grid(self, n_segments: int):
        """The heightfield grid the trials of ``n_segments`` ran on."""
        return self.sweep.sim_config(n_segments).robot.grid

    def trial_obs(self, obs: dict, i: int) -> dict:
        one = _slice_obs(obs, i)
        one["diverged_flag"] = one["diverged"]
        # (T,) as fit_phaser_from_obs documents; samples off the terrain are left out like diverged ones.
        off = leave_mask(one, self.terrain_grid(int(one["seg_pos"].shape[1])))
        one["diverged"] = np.asarray(one["diverged_series"], bool) | off
        return one

    # ---- rows ----------------------------------------------------------------------------------
    def summarize(self, chunk_ids: np.ndarray, obs: dict, chunk_id: int | None = None):
        """Rows of the trials ``chunk_ids`` (one chunk). A metric that raises stops the run with a
        ``ChunkError`` naming the chunk and the case: no NaN rows, and the chunk stays pending."""
        import pandas as pd

        from segwalk_mjx.metrics.gait import SUMMARY_KEYS, summarize_batch

        sweep = self.sweep
        n = int(obs["seg_pos"].shape[2])
        cases = sweep.case_of(chunk_ids)
        # A trial that walked off the terrain ends where it left it (terrain_edge); one whose
        # physics diverged first stays a diverged trial.
        leave = walk_offs(obs, self.terrain_grid(n))
        left = leave >= 0
        metrics = {k: np.full(len(chunk_ids), np.nan) for k in SUMMARY_KEYS}
        metrics["fell"] = np.zeros(len(chunk_ids), bool)
        metrics["diverged"] = np.zeros(len(chunk_ids), bool)
        phase_ok = np.ones(len(chunk_ids), bool)
        for case_id in np.unique(cases):
            idx = np.flatnonzero(cases == case_id)
            phaser = self.phasers[int(case_id)]
            if phaser is None:
                phase_ok[idx] = False
            stays, parts = idx[~left[idx]], [(i, leave[i]) for i in idx[left[idx]]]
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # NaN windows of diverged trials
                    summarize = functools.partial(
                        summarize_batch,
                        phaser=phaser if phaser is not None else _NaNPhaser(),
                        nominal_height=self.nominal_height,
                        body_length=n * dims.SEGMENT_SPACING,
                        **self.summary_options,
                    )
                    results = [(stays, summarize(_slice_obs(obs, stays)))] if len(stays) else []
                    # Each trial that left the terrain alone, on its samples before it left.
                    results += [
                        (np.array([i]), summarize(truncate_obs(_slice_obs(obs, [i]), stop))) for i, stop in parts
                    ]
            except Exception as exc:
                first = str(exc).splitlines()[0][:300] if str(exc) else ""
                ids = chunk_ids[idx]
                raise ChunkError(
                    f"metrics of chunk {chunk_id} failed for {sweep.cases[int(case_id)].describe()} "
                    f"(trials {int(ids.min())}..{int(ids.max())}): {type(exc).__name__}: {first}; the chunk is not "
                    f"saved, and `segwalk resume {self.store.path}` runs it again"
                ) from exc
            for where, res in results:
                for k in SUMMARY_KEYS:
                    metrics[k][where] = res[k]
        table = sweep.trial_table(chunk_ids)
        table.update(sweep.trial_params(chunk_ids))
        diverged = (np.asarray(obs["diverged"], bool) & ~left) | metrics["diverged"].astype(bool)
        for k in SUMMARY_KEYS:
            if k not in ("diverged", "fell"):
                table[k] = metrics[k].astype(np.float64)
        table["diverged"] = diverged
        table["diverged_step"] = np.asarray(obs["diverged_step"], np.int64)
        if "contact_cap_hit" in obs:  # only with physics.contact_cap: older tables stay as they were
            table["contact_cap_hit"] = np.asarray(obs["contact_cap_hit"], bool)
        elif any(sweep.contact_caps.values()):  # a robot length without a cap in a sweep with one
            table["contact_cap_hit"] = np.zeros(len(chunk_ids), bool)
        table["fell"] = metrics["fell"].astype(bool) & ~diverged
        # Whole traversals: the body centroid ends past the last point the terrain's feature can
        # reach (terrains without a feature count as traversed).
        centroid_x = np.asarray(obs["seg_pos"][:, :, :, 0], np.float64).mean(axis=-1)  # (B, T) m
        last = np.take_along_axis(centroid_x, np.where(left, np.maximum(leave - 1, 0), -1)[:, None], axis=1)[:, 0]
        table["progress_m"] = last - centroid_x[:, 0]
        from segwalk_mjx.terrain.kinds import feature_end

        ends = np.array([feature_end(t) for t in table["terrain"]], np.float64)
        table["traversed"] = np.where(np.isnan(ends), True, last > ends) & ~diverged
        table["left_terrain"] = left
        table["left_terrain_s"] = np.where(left, np.asarray(obs["time"], np.float64).reshape(-1)[leave], np.nan)
        table["phase_ok"] = phase_ok & ~diverged
        # True in every row: a failed metric stops the run (ChunkError); kept for the table format.
        table["metrics_ok"] = np.ones(len(chunk_ids), bool)
        return pd.DataFrame(table)

    def timeseries_arrays(self, chunk_ids: np.ndarray, obs: dict) -> dict[int, dict]:
        """trial_id -> arrays of the kept time series among ``chunk_ids``."""
        sweep = self.sweep
        every = sweep.output["timeseries_every"]
        keep = sweep.output["timeseries_trials"]
        series: dict[int, dict] = {}
        if keep <= 0:
            return series
        cases = sweep.case_of(chunk_ids)
        params = sweep.trial_params(chunk_ids)
        for i, tid in enumerate(chunk_ids):
            if tid - sweep.cases[int(cases[i])].first_trial >= keep:
                continue
            arrays = {}
            for k, v in obs.items():
                if k == "time":
                    arrays[k] = np.asarray(v)[::every]
                elif np.ndim(v[i]) >= 1 and k not in ("diverged",):
                    arrays[k] = np.asarray(v[i])[::every]
                else:
                    arrays[k] = np.asarray(v[i])
            arrays.update(
                trial_id=np.int64(tid),
                case_id=np.int64(cases[i]),
                seed=np.int64(sweep.seed),
                n_segments=np.int64(obs["seg_pos"].shape[2]),
                terrain=np.array(sweep.cases[int(cases[i])].terrain),
                sample_dt=np.float64(float(np.asarray(obs["time"])[1] - np.asarray(obs["time"])[0]) * every)
                if len(obs["time"]) > 1
                else np.float64(np.nan),
                **{f"param_{k}": np.float64(v[i]) for k, v in params.items()},
            )
            series[int(tid)] = arrays
        return series

    def finish_chunk(self, chunk: Chunk, obs: dict, t0: float):
        frame = self.summarize(chunk.trial_ids, obs, chunk.chunk_id)
        self.record_chunk(chunk, frame, self.timeseries_arrays(chunk.trial_ids, obs), t0)

    def record_chunk(self, chunk: Chunk, frame, series: dict[int, dict], t0: float):
        """Write a summarised chunk (rows, kept time series), then its ledger line."""
        store = self.store
        files = {store.relative(store.chunk_path(chunk.chunk_id)): store.write_chunk(chunk.chunk_id, frame)}
        for tid, arrays in series.items():
            path = store.timeseries_path(tid)
            files[store.relative(path)] = atomic_write_npz(path, arrays)
        # The Phasers its rows used: checked by parsing (a refit may rewrite them), not by checksum.
        for c in np.unique(self.sweep.case_of(chunk.trial_ids)):
            files[store.relative(store.phaser_path(int(c)))] = None
        entry = {
            "chunk": chunk.chunk_id,
            "n_segments": chunk.n_segments,
            "trials": len(chunk.trial_ids),
            "diverged": int(frame["diverged"].sum()),
            "fell": int(frame["fell"].sum()),
            **({"contact_cap_hit": int(frame["contact_cap_hit"].sum())} if "contact_cap_hit" in frame else {}),
            "t": round(time.time(), 3),
            "wall_s": round(time.time() - t0, 3),
            # Rollout back on the host: the gaps between chunks' collected_t are the device's
            # pace, t - collected_t the host's share of a chunk (absent for Ray runs).
            **({"collected_t": self.collected_at.pop(chunk.chunk_id)} if chunk.chunk_id in self.collected_at else {}),
            "session": self.session,
            "files": files,
        }
        self.store.append_ledger(entry)
        self.done_trials += entry["trials"]
        self.done_diverged += entry["diverged"]
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(trials=f"{self.done_trials}/{self.sweep.n_trials}", diverged=self.done_diverged)

    def submit_finish(self, chunk: Chunk, obs: dict, t0: float):
        """Finish a chunk now, or (overlap) in the worker thread after the previous one."""
        if not self.overlap:
            self.finish_chunk(chunk, obs, t0)
            return
        import concurrent.futures

        if self._pool is None:
            self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="segwalk-finish")
        self.drain()  # at most one chunk being finished while the next one simulates
        self._pending_finish = self._pool.submit(self.finish_chunk, chunk, obs, t0)

    def drain(self):
        if self._pending_finish is not None:
            future, self._pending_finish = self._pending_finish, None
            future.result()  # re-raises a failure of the worker

    # ---- groups ------------------------------------------------------------------------------
    def run_group(self, group: tuple[int, float], pending: list[Chunk]):
        """Run the pending chunks of one (segment count, duration) group on one compiled simulator."""
        sweep = self.sweep
        sim = group_simulator(sweep, group, self.batch_block.get(str(group[0])))
        m = sweep.calibration_count
        pending_ids = set(int(t) for c in pending for t in c.trial_ids)
        case_ids = sorted(set(int(c) for ch in pending for c in sweep.case_of(ch.trial_ids)))
        need = [c for c in case_ids if not self.load_phaser(c)]
        # Calibration trials no longer pending (their chunks are done, the Phaser file is gone):
        # rerun them as a dedicated batch.
        orphan = [c for c in need if not set(sweep.calibration_ids(sweep.cases[c]).tolist()) <= pending_ids]
        if orphan:
            self.calibrate_dedicated(sim, orphan)
        acc: dict[int, dict[int, dict]] = {c: {} for c in need if c not in orphan}
        buffer: list[tuple[Chunk, dict, float]] = []
        # Launch slots: with overlap each device holds a second chunk queued behind the one it
        # runs, so it starts the next chunk at once instead of waiting for the host to collect
        # this one, fit a Phaser and hand it to the writer (a chunk computes the same either way).
        free = list(self.devices or [None]) * (CHUNKS_ON_DEVICE if self.overlap else 1)
        in_flight: list = []  # (chunk, launched rollout, start time, device), oldest first
        queue = list(pending)
        while queue or in_flight:
            while queue and free:
                chunk, device = queue.pop(0), free.pop(0)
                in_flight.append((chunk, self.launch(sim, chunk.trial_ids, device), time.time(), device))
            chunk, launched, t0, device = in_flight.pop(0)
            obs = self.collect(sim, launched, len(chunk.trial_ids))
            self.collected_at[chunk.chunk_id] = round(time.time(), 3)
            free.append(device)
            ids = chunk.trial_ids
            for i, tid in enumerate(ids):
                c = int(tid) // sweep.trials
                if c in acc and int(tid) - sweep.cases[c].first_trial < m:
                    acc[c][int(tid)] = self.trial_obs(obs, i)
            for c in [c for c, got in acc.items() if len(got) == m]:
                got = acc.pop(c)
                self.fit_phaser(c, [got[t] for t in sorted(got)])
            buffer.append((chunk, obs, t0))
            still = []
            for ch, ob, start in buffer:
                if all(int(c) in self.phasers for c in np.unique(sweep.case_of(ch.trial_ids))):
                    self.submit_finish(ch, ob, start)
                else:
                    still.append((ch, ob, start))
            buffer = still
        if buffer or acc:  # pragma: no cover - the chunk layout guarantees this never happens
            raise RuntimeError(f"internal: chunks {[c.chunk_id for c, _, _ in buffer]} lack a Phaser")

    def calibrate_dedicated(self, sim, case_ids: list[int]):
        for c, (arrays, phaser) in self.calibration_phasers(sim, case_ids).items():
            self.save_phaser(c, arrays, phaser)

    def calibration_phasers(self, sim, case_ids: list[int]) -> dict[int, tuple[dict, object]]:
        """Simulate the calibration trials of ``case_ids`` in chunk-size batches and fit each
        case's Phaser: case_id -> ``fit_phaser_arrays`` output."""
        sweep = self.sweep
        ids = np.concatenate([sweep.calibration_ids(sweep.cases[c]) for c in case_ids])
        got: dict[int, dict] = {}
        for start in range(0, len(ids), sweep.chunk_size):
            part = ids[start : start + sweep.chunk_size]
            obs = self.simulate(sim, part)
            for i, tid in enumerate(part):
                got[int(tid)] = self.trial_obs(obs, i)
        order = sweep.metrics["phaser_order"]
        return {
            c: fit_phaser_arrays([got[int(t)] for t in sweep.calibration_ids(sweep.cases[c])], order) for c in case_ids
        }

    def run(self):
        from tqdm import tqdm

        sweep, store = self.sweep, self.store
        chunks = sweep.chunks()
        done = {c: e for c, e in store.done_chunks().items() if c not in self.rerun}
        self.done_trials = sum(len(c.trial_ids) for c in chunks if c.chunk_id in done)
        self.done_diverged = sum(int(done[c]["diverged"]) for c in done)
        pending = [c for c in chunks if c.chunk_id not in done]
        done_count = len(chunks) - len(pending)
        if self.segments is not None:  # this session's share; the others' chunks are neither done nor counted
            pending = [c for c in pending if c.n_segments in self.segments]
        self.bar = tqdm(
            total=done_count + len(pending),
            initial=done_count,
            unit="chunk",
            desc=sweep.name,
            file=sys.stderr,
            disable=not self.progress,
            dynamic_ncols=True,
            smoothing=0.1,
        )
        try:
            for key in sweep.group_keys():
                group = [c for c in pending if c.group == key]
                if group:
                    self.run_group(key, group)
            self.drain()
        except KeyboardInterrupt:
            from segwalk_mjx import signals

            signals.acknowledge()
            if self._pool is not None:  # stop now; a chunk being written is lost, not torn
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None
            raise
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
            self.bar.close()

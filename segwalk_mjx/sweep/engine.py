"""Running a sweep: simulators per segment count, fixed-size chunks, calibration, results.

Flow of :func:`run_sweep` (``segwalk run``) and :func:`resume_sweep` (``segwalk resume``):

1. The results directory is checked (another sweep there, an unfinished run of this one, not
   writable: one-line ``UserError``), locked, and ``manifest.json`` is written with status
   ``running``.
2. Per segment count (one ``Simulator`` each, created once per process and cached by its
   ``SimConfig`` and sub-batch size), the pending chunks run in the order of ``Sweep.chunks()``.
   On GPU every rollout has exactly ``chunk_size`` trials (a short chunk is padded by repeating
   its last trial and the padding dropped), so each simulator compiles once; on CPU a chunk
   runs as sub-batches of ``batch_block`` trials (``batch_blocks``), one compilation for any
   chunk size.
3. Phase calibration: a case's Phaser is fitted (``fit_phaser_from_obs``) on the observations of
   its first min(calibration_trials, trials) trials, which the chunk layout puts first in the
   group (see ``config``), so they are simulated as part of ordinary chunks and not twice. The
   Phaser is saved to ``phasers/`` before any row that uses it; resume reloads it. If those
   trials' chunks were finished but the Phaser file is gone, the calibration trials are rerun
   as a dedicated batch. A failed fit (too little data) leaves the phase metrics NaN for that
   case (``phase_ok = False``) and the run goes on; a warning is logged once.
4. Per chunk: ``trial_keys(seed, ids)``, per-trial parameters, terrain codes -> ``rollout`` ->
   ``summarize_batch`` per case -> rows, written atomically to ``chunks/``, kept time series to
   ``timeseries/``, then one ledger line (fsync). On an accelerator the summary and writes of
   chunk k run in a worker thread while chunk k+1 simulates (host metrics cost about 10 ms per
   3-segment trial, a sizeable share of a GPU chunk); on CPU they run inline (``SEGWALK_OVERLAP=0|1``
   overrides). A kill loses at most the chunks in flight: the one simulating (plus, with overlap,
   the one being written; with ``chunk_size`` smaller than the calibration block, the chunks
   holding a case's block, which wait for its Phaser).
5. At the end ``trials.parquet`` (all rows sorted by trial_id) and the completed manifest.

Determinism: per-trial results depend on (seed, trial_id, parameters) and on what the manifest's
``results_depend_on`` records (platform, device kind, XLA flags, sub-batch sizes, versions).
On CPU every trial runs through one program compiled for ``batch_block`` trials, so chunk size
and batch position do not matter: bit-identical tables (README, "Reproducibility"). On x86 CPUs,
XLA's vectorised code also rounds differently in SIMD lanes and remainder loops when FMA is
available (and chaotic contact dynamics amplify a 1-ulp difference within a second), so
:func:`configure_runtime` adds ``--xla_cpu_max_isa=AVX`` (no FMA) to ``XLA_FLAGS`` by default;
``deterministic_cpu=False`` (``--native-cpu-math``) turns it off. ``resume`` keeps both.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.metadata
import os
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from segwalk_mjx.control.params import PARAM_NAMES, ControllerParams
from segwalk_mjx.model import dims
from segwalk_mjx.sweep.config import (
    Chunk,
    Sweep,
    SweepError,
    UserError,
    load_sweep,
    sweep_from_dict,
    sweep_hash,
)
from segwalk_mjx.sweep.store import ResultsDir, atomic_write_bytes, atomic_write_npz, atomic_write_parquet, now_iso

DEFAULT_CACHE_DIR = "~/.cache/segwalk_mjx/jax"
CPU_DETERMINISM_FLAG = "--xla_cpu_max_isa=AVX"
NOMINAL_ROLL = -0.8  # rad, stance roll of the nominal standing height used by the fall test

_SIMULATORS: dict = {}


# ---------------------------------------------------------------------------------------------
# Runtime (JAX platform, XLA flags, compilation cache).


@dataclasses.dataclass
class Runtime:
    device: str | None = None  # "cpu" | "gpu" | None (JAX's choice)
    cache_dir: str | None = None  # None: $SEGWALK_CACHE_DIR or DEFAULT_CACHE_DIR
    use_cache: bool = True
    deterministic_cpu: bool = True
    devices: str | None = None  # "all" or a count: shard each chunk's trials over that many devices


def _backends_initialized() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except Exception:  # pragma: no cover - private API moved
        return False


def configure_runtime(rt: Runtime, log=None) -> dict:
    """Apply device, XLA flags and compilation cache before any JAX computation.

    Returns a dict describing the runtime for the manifest. Raises UserError for a requested
    GPU that JAX cannot see.
    """
    log = log or _stderr
    import jax

    info: dict = {}
    initialized = _backends_initialized()
    flags = os.environ.get("XLA_FLAGS", "")
    if rt.deterministic_cpu and platform.machine().lower() in ("x86_64", "amd64") and "xla_cpu_max_isa" not in flags:
        if initialized:
            log(
                "warning: JAX is already initialised; cannot add " + CPU_DETERMINISM_FLAG + " (CPU results may "
                "depend on the chunk size)"
            )
        else:
            os.environ["XLA_FLAGS"] = (flags + " " + CPU_DETERMINISM_FLAG).strip()
    info["xla_flags"] = os.environ.get("XLA_FLAGS", "")
    info["deterministic_cpu"] = rt.deterministic_cpu
    if rt.device is not None:
        if rt.device not in ("cpu", "gpu"):
            raise UserError(f"--device={rt.device!r} not in (cpu, gpu)")
        platforms = {"cpu": "cpu", "gpu": "cuda"}[rt.device]
        if not initialized:
            os.environ["JAX_PLATFORMS"] = platforms
            jax.config.update("jax_platforms", platforms)
    if rt.use_cache:
        cache = rt.cache_dir or os.environ.get("SEGWALK_CACHE_DIR") or DEFAULT_CACHE_DIR
        cache = os.path.abspath(os.path.expanduser(cache))
        try:
            os.makedirs(cache, exist_ok=True)
            jax.config.update("jax_compilation_cache_dir", cache)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
            jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
            info["cache_dir"] = cache
        except OSError as exc:
            log(f"warning: compilation cache {cache} unusable ({exc.strerror}); compiling without it")
            info["cache_dir"] = None
    else:
        info["cache_dir"] = None
    try:
        devices = jax.devices()
    except Exception as exc:
        if rt.device == "gpu":
            first = str(exc).splitlines()[0] if str(exc) else ""
            raise UserError(
                f"--device gpu: JAX cannot use a GPU here ({type(exc).__name__}: {first}); "
                "install a CUDA build of jax or use --device cpu"
            ) from None
        raise
    if rt.device == "gpu" and devices[0].platform not in ("gpu", "cuda", "rocm"):
        raise UserError(f"--device gpu: JAX sees no GPU (devices: {devices[0].platform}); use --device cpu")
    info["platform"] = devices[0].platform
    info["device_kind"] = devices[0].device_kind
    info["device_count"] = len(devices)
    info["devices_used"] = 1
    if rt.devices is not None:
        want = len(devices) if rt.devices == "all" else rt.devices
        try:
            want = int(want)
        except ValueError:
            raise UserError(f"--devices={rt.devices!r}: use 'all' or a count in [1, {len(devices)}]") from None
        if not 1 <= want <= len(devices):
            raise UserError(f"--devices={rt.devices}: {len(devices)} device(s) here; use 'all' or 1..{len(devices)}")
        info["devices_used"] = want
    return info


def get_simulator(cfg, batch_block: int | None = None):
    """The process-wide Simulator of ``cfg`` (compiled once per shape and sub-batch size)."""
    from segwalk_mjx.sim.rollout import Simulator

    sim = _SIMULATORS.get((cfg, batch_block))
    if sim is None:
        sim = _SIMULATORS[(cfg, batch_block)] = Simulator(cfg, batch_block=batch_block)
    return sim


def batch_blocks(sweep: Sweep, platform: str | None, keep: dict | None = None) -> dict:
    """Trials per sub-batch for each segment count of ``sweep`` on ``platform`` (manifest keys
    are strings); values in ``keep`` (an earlier session's) win."""
    from segwalk_mjx.model.builder import build_model
    from segwalk_mjx.sim.rollout import auto_batch_block

    out = {}
    for n in sweep.groups():
        kept = (keep or {}).get(str(n))
        nv = build_model(sweep.sim_config(n).robot).nv
        out[str(n)] = int(kept) if kept is not None else auto_batch_block(platform or "cpu", nv)
    return out


def results_depend_on(info: dict, versions: dict) -> dict:
    """What a trial's numbers depend on besides (seed, trial_id, parameters), for the manifest."""
    blocks = info.get("batch_block") or {}
    return {
        "platform": info.get("platform"),
        "device_kind": info.get("device_kind"),
        "xla_flags": info.get("xla_flags"),
        "batch_block": blocks,
        "versions": {k: versions.get(k) for k in ("jax", "jaxlib", "mujoco", "mujoco-mjx")},
        # Sub-batches of a fixed size: bit-identical at any chunk size and batch position.
        "chunk_size_independent": bool(blocks) and all(int(b) > 0 for b in blocks.values()),
    }


# ---------------------------------------------------------------------------------------------
# Provenance.


def package_versions() -> dict:
    out = {}
    for name in ("segwalk_mjx", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "scipy", "pandas", "pyarrow"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    out["python"] = platform.python_version()
    return out


def git_info() -> dict:
    root = Path(__file__).resolve().parents[2]
    info = {"commit": None, "dirty": None}
    try:
        info["commit"] = (
            subprocess.run(
                ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, check=True
            ).stdout.strip()
            or None
        )
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout
        info["dirty"] = bool(dirty.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return info


# ---------------------------------------------------------------------------------------------
# Helpers.


def _stderr(msg: str):
    try:
        from tqdm import tqdm

        tqdm.write(msg, file=sys.stderr)
    except ImportError:  # pragma: no cover
        print(msg, file=sys.stderr)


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


def _diff_resolved(a: dict, b: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        key = f"{prefix}{k}"
        va, vb = a.get(k, "<unset>"), b.get(k, "<unset>")
        if isinstance(va, dict) and isinstance(vb, dict) and not ({"range", "uniform"} & (set(va) | set(vb))):
            out += _diff_resolved(va, vb, key + ".")
        elif va != vb:
            out.append(f"{key} {va!r} -> {vb!r}")
    return out


# ---------------------------------------------------------------------------------------------
# The run.


class _Run:
    def __init__(self, sweep: Sweep, store: ResultsDir, manifest: dict, *, nan_trial_ids, progress, log, overlap=False):
        self.sweep = sweep
        self.overlap = overlap  # summarise/write chunk k in a worker thread while chunk k+1 simulates
        self._pool = None
        self._pending_finish = None
        self.store = store
        self.manifest = manifest
        self.nan_ids = np.asarray(sorted(set(int(i) for i in nan_trial_ids)), dtype=np.int64)
        self.progress = progress
        self.log = log
        self.warned: set[str] = set()
        self.phasers: dict[int, object] = {}  # case_id -> Phaser | None (failed)
        self.failed_cases: set[int] = set()
        self.metric_failures = 0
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
        self.devices = None  # shard chunks over these (None: one device)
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
        """Load a saved phaser (or failure marker) into ``self.phasers``; False if none saved."""
        from segwalk_mjx.metrics.phaser import Phaser

        if case_id in self.phasers:
            return True
        path = self.store.phaser_path(case_id)
        if not path.is_file():
            return False
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError):
            return False
        if bool(data.get("failed", False)):
            self.phasers[case_id] = None
            self.failed_cases.add(case_id)
        else:
            self.phasers[case_id] = Phaser.from_dict(data)
        return True

    def fit_phaser(self, case_id: int, trial_obs: list[dict]):
        from segwalk_mjx.metrics.gait import fit_phaser_from_obs

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                phaser = fit_phaser_from_obs(trial_obs, order=self.sweep.metrics["phaser_order"])
            arrays = phaser.to_dict()
            atomic_write_npz(self.store.phaser_path(case_id), arrays)
            self.phasers[case_id] = phaser
        except Exception as exc:  # too little data, degenerate signals, ...
            msg = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
            atomic_write_npz(self.store.phaser_path(case_id), {"failed": np.array(True), "error": np.array(msg)})
            self.phasers[case_id] = None
            self.failed_cases.add(case_id)
            self.warn_once(
                "phaser",
                f"Phaser fit failed for {self.sweep.cases[case_id].describe()} ({msg}); phase metrics of "
                "such cases are NaN (phase_ok = False). Reported once; see the manifest for the count.",
            )

    # ---- simulation --------------------------------------------------------------------------
    def simulate(self, sim, ids: np.ndarray) -> dict:
        """Rollout of the real trial ids ``ids`` padded to chunk_size; returns unpadded obs."""
        return self.collect(sim, self.launch(sim, ids, None), len(ids))

    def launch(self, sim, ids: np.ndarray, device):
        """Start the rollout of ``ids`` (padded to chunk_size on GPU) on ``device`` (None: default)."""
        from segwalk_mjx.sim.rollout import trial_keys

        real = len(ids)
        # Sub-batches (CPU) compile once for any length; the simulator pads to whole sub-batches.
        size = real if sim.batch_block else self.sweep.chunk_size
        padded = np.concatenate([ids, np.full(size - real, ids[-1], dtype=np.int64)])
        values = self.sweep.trial_params(padded)
        params = ControllerParams(*[np.asarray(values[k], dtype=np.float32) for k in PARAM_NAMES])
        codes = self.sweep.terrain_codes(padded)
        nan_mask = np.isin(padded, self.nan_ids)
        devices = None if device is None else [device]
        return sim.launch(trial_keys(self.sweep.seed, padded), params, codes, nan_mask=nan_mask, devices=devices)

    @staticmethod
    def collect(sim, launched, real: int) -> dict:
        out = sim.collect(launched)
        return {k: (v if k == "time" else np.asarray(v)[:real]) for k, v in out.items()}

    @staticmethod
    def trial_obs(obs: dict, i: int) -> dict:
        one = _slice_obs(obs, i)
        one["diverged_flag"] = one["diverged"]
        one["diverged"] = one["diverged_series"]  # (T,) as fit_phaser_from_obs documents
        return one

    # ---- rows ----------------------------------------------------------------------------------
    def summarize(self, chunk_ids: np.ndarray, obs: dict):
        import pandas as pd

        from segwalk_mjx.metrics.gait import SUMMARY_KEYS, summarize_batch

        sweep = self.sweep
        n = int(obs["seg_pos"].shape[2])
        cases = sweep.case_of(chunk_ids)
        metrics = {k: np.full(len(chunk_ids), np.nan) for k in SUMMARY_KEYS}
        metrics["fell"] = np.zeros(len(chunk_ids), bool)
        metrics["diverged"] = np.zeros(len(chunk_ids), bool)
        phase_ok = np.ones(len(chunk_ids), bool)
        metrics_ok = np.ones(len(chunk_ids), bool)
        for case_id in np.unique(cases):
            idx = np.flatnonzero(cases == case_id)
            phaser = self.phasers[int(case_id)]
            if phaser is None:
                phase_ok[idx] = False
            sub = _slice_obs(obs, idx)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    res = summarize_batch(
                        sub,
                        phaser if phaser is not None else _NaNPhaser(),
                        nominal_height=self.nominal_height,
                        body_length=n * dims.SEGMENT_SPACING,
                        **self.summary_options,
                    )
                for k in SUMMARY_KEYS:
                    metrics[k][idx] = res[k]
            except Exception as exc:
                self.metric_failures += len(idx)
                metrics_ok[idx] = False
                phase_ok[idx] = False
                self.warn_once(
                    "metrics",
                    f"summarize_batch failed for {sweep.cases[int(case_id)].describe()} "
                    f"({type(exc).__name__}: {str(exc).splitlines()[0][:200] if str(exc) else ''}); its metrics are "
                    "NaN (metrics_ok = False). Reported once; see the manifest for the count.",
                )
        table = sweep.trial_table(chunk_ids)
        table.update(sweep.trial_params(chunk_ids))
        diverged = np.asarray(obs["diverged"], bool) | metrics["diverged"].astype(bool)
        for k in SUMMARY_KEYS:
            if k not in ("diverged", "fell"):
                table[k] = metrics[k].astype(np.float64)
        table["diverged"] = diverged
        table["diverged_step"] = np.asarray(obs["diverged_step"], np.int64)
        table["fell"] = metrics["fell"].astype(bool) & ~diverged
        table["phase_ok"] = phase_ok & ~diverged
        table["metrics_ok"] = metrics_ok
        return pd.DataFrame(table)

    def write_timeseries(self, chunk_ids: np.ndarray, obs: dict):
        sweep = self.sweep
        every = sweep.output["timeseries_every"]
        keep = sweep.output["timeseries_trials"]
        if keep <= 0:
            return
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
            atomic_write_npz(self.store.timeseries_path(int(tid)), arrays)

    def finish_chunk(self, chunk: Chunk, obs: dict, t0: float):
        frame = self.summarize(chunk.trial_ids, obs)
        self.store.write_chunk(chunk.chunk_id, frame)
        self.write_timeseries(chunk.trial_ids, obs)
        entry = {
            "chunk": chunk.chunk_id,
            "n_segments": chunk.n_segments,
            "trials": len(chunk.trial_ids),
            "diverged": int(frame["diverged"].sum()),
            "fell": int(frame["fell"].sum()),
            "t": round(time.time(), 3),
            "wall_s": round(time.time() - t0, 3),
            "session": self.session,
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
    def run_group(self, n_segments: int, pending: list[Chunk]):
        sweep = self.sweep
        sim = get_simulator(sweep.sim_config(n_segments), self.batch_block.get(str(n_segments)))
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
        free = list(self.devices or [None])  # devices without a chunk in flight
        in_flight: list = []  # (chunk, launched rollout, start time, device), oldest first
        queue = list(pending)
        while queue or in_flight:
            while queue and free:
                chunk, device = queue.pop(0), free.pop(0)
                in_flight.append((chunk, self.launch(sim, chunk.trial_ids, device), time.time(), device))
            chunk, launched, t0, device = in_flight.pop(0)
            obs = self.collect(sim, launched, len(chunk.trial_ids))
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
        sweep = self.sweep
        ids = np.concatenate([sweep.calibration_ids(sweep.cases[c]) for c in case_ids])
        got: dict[int, dict] = {}
        for start in range(0, len(ids), sweep.chunk_size):
            part = ids[start : start + sweep.chunk_size]
            obs = self.simulate(sim, part)
            for i, tid in enumerate(part):
                got[int(tid)] = self.trial_obs(obs, i)
        for c in case_ids:
            cal = sweep.calibration_ids(sweep.cases[c])
            self.fit_phaser(c, [got[int(t)] for t in cal])

    def run(self):
        from tqdm import tqdm

        sweep, store = self.sweep, self.store
        chunks = sweep.chunks()
        done = store.done_chunks()
        self.done_trials = sum(len(c.trial_ids) for c in chunks if c.chunk_id in done)
        self.done_diverged = sum(int(done[c]["diverged"]) for c in done)
        pending = [c for c in chunks if c.chunk_id not in done]
        self.bar = tqdm(
            total=len(chunks),
            initial=len(chunks) - len(pending),
            unit="chunk",
            desc=sweep.name,
            file=sys.stderr,
            disable=not self.progress,
            dynamic_ncols=True,
            smoothing=0.1,
        )
        try:
            for n in sweep.groups():
                group = [c for c in pending if c.n_segments == n]
                if group:
                    self.run_group(n, group)
            self.drain()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
            self.bar.close()


def _finalize(sweep: Sweep, store: ResultsDir):
    import pandas as pd

    frames = [pd.read_parquet(store.chunk_path(c.chunk_id)) for c in sweep.chunks()]
    df = pd.concat(frames, ignore_index=True).sort_values("trial_id", kind="stable").reset_index(drop=True)
    ids = df["trial_id"].to_numpy()
    if len(ids) != sweep.n_trials or not np.array_equal(ids, np.arange(sweep.n_trials)):
        raise RuntimeError(
            f"results in {store.path} are inconsistent: {len(ids)} rows for {sweep.n_trials} trials "
            f"({len(ids) - len(np.unique(ids))} duplicate trial ids)"
        )
    atomic_write_parquet(store.trials_path, df)
    return df


def _clean_temp_files(store: ResultsDir):
    for d in (store.path, store.chunks_dir, store.phasers_dir, store.timeseries_dir):
        if d.is_dir():
            for p in d.glob(".*.tmp*"):
                with contextlib.suppress(OSError):
                    p.unlink()


def _counts(sweep: Sweep) -> dict:
    return {
        "cases": len(sweep.cases),
        "trials": sweep.n_trials,
        "chunks": len(sweep.chunks()),
        "groups": sweep.groups(),
        "chunk_size": sweep.chunk_size,
    }


def _execute(sweep: Sweep, store: ResultsDir, manifest: dict, *, nan_trial_ids, progress, log) -> dict:
    session = manifest["sessions"][-1]
    t0 = time.time()
    overlap = (session.get("platform") or "cpu").lower() != "cpu"
    if os.environ.get("SEGWALK_OVERLAP") in ("0", "1"):
        overlap = os.environ["SEGWALK_OVERLAP"] == "1"
    session["overlap"] = overlap
    run = _Run(sweep, store, manifest, nan_trial_ids=nan_trial_ids, progress=progress, log=log, overlap=overlap)
    try:
        run.run()
    except BaseException:
        session.update(end_time=now_iso(), wall_s=round(time.time() - t0, 3), status="interrupted")
        with contextlib.suppress(Exception):
            store.write_manifest(manifest)
        raise
    df = _finalize(sweep, store)
    # Count failed phasers of cases finished in earlier sessions too.
    for case in sweep.cases:
        if case.case_id not in run.phasers:
            run.load_phaser(case.case_id)
    failed = sorted(run.failed_cases)
    session.update(end_time=now_iso(), wall_s=round(time.time() - t0, 3), status="complete")
    results = {
        "trials": int(len(df)),
        "diverged": int(df["diverged"].sum()),
        "fell": int(df["fell"].sum()),
        "locked": int(np.isfinite(df["lock_time_periods"]).sum()),
        "phase_failed_cases": len(failed),
        "metric_failed_trials": int((~df["metrics_ok"]).sum()),
    }
    manifest.update(
        status="complete",
        end_time=now_iso(),
        wall_s=round(sum(s.get("wall_s", 0.0) for s in manifest["sessions"]), 3),
        results=results,
    )
    store.write_manifest(manifest)
    if results["diverged"]:
        log(f"{results['diverged']} of {results['trials']} trials diverged (flagged in trials.parquet)")
    if failed:
        log(f"Phaser fit failed for {len(failed)} of {len(sweep.cases)} cases; their phase metrics are NaN")
    return {"status": "complete", "path": str(store.path), **results, "wall_s": manifest["wall_s"]}


def _new_session(argv, runtime_info) -> dict:
    return {"start_time": now_iso(), "argv": list(argv or sys.argv), "pid": os.getpid(), **(runtime_info or {})}


def prepare_run_dir(sweep: Sweep, out) -> ResultsDir | dict:
    """Check ``out`` for ``segwalk run``: a ResultsDir to start in, or a dict if already complete."""
    store = ResultsDir(out)
    p = store.path
    if p.exists() and not p.is_dir():
        raise UserError(f"cannot write results directory {p}: it is a file; choose another --out")
    if store.has_manifest():
        m = store.read_manifest()
        if m.get("sweep_hash") != sweep.hash:
            raise UserError(
                f"--out {p} already holds results of another sweep ({m.get('name')!r}, hash "
                f"{str(m.get('sweep_hash'))[:12]} vs {sweep.hash[:12]}); choose another --out, or continue that "
                f"sweep with `segwalk resume {p}`"
            )
        if m.get("status") == "complete" and store.trials_path.is_file():
            return {"status": "already complete", "path": str(p), **m.get("results", {})}
        raise UserError(f"--out {p} holds an unfinished run of this sweep; continue it with `segwalk resume {p}`")
    if p.is_dir() and not store.is_empty_dir():
        raise UserError(f"--out {p} is not empty and holds no segwalk manifest; choose another --out")
    # Walk up to the first existing parent to report a file in the way or a read-only place.
    parent = p
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UserError(f"cannot write results directory {p}: {parent} is a file; choose another --out")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"cannot write results directory {p}: {parent} is not writable; choose another --out")
    return store


def run_sweep(
    sweep: Sweep,
    out,
    *,
    sweep_text: str | None = None,
    sweep_file: str | None = None,
    overrides: dict | None = None,
    runtime: Runtime | None = None,
    argv=None,
    progress: bool = True,
    nan_trial_ids=(),
    log=None,
) -> dict:
    """Run ``sweep`` into the new results directory ``out`` (see the module docstring).

    ``nan_trial_ids`` (testing hook): these trials start with NaN velocities and must come out
    flagged as diverged.
    """
    log = log or _stderr
    prepared = prepare_run_dir(sweep, out)
    if isinstance(prepared, dict):
        log(f"{prepared['path']} already holds the complete results of this sweep; nothing to do")
        return prepared
    store = prepared
    runtime = runtime or Runtime()
    info = configure_runtime(runtime, log=log)  # before creating anything: a missing GPU leaves no trace
    info["batch_block"] = batch_blocks(sweep, info.get("platform"))
    store.create()
    store.lock()
    try:
        manifest = start_results_dir(
            sweep,
            store,
            sweep_text=sweep_text,
            sweep_file=sweep_file,
            overrides=overrides,
            argv=argv,
            runtime_info=info,
            deterministic_cpu=runtime.deterministic_cpu,
            nan_trial_ids=nan_trial_ids,
        )
        return _execute(sweep, store, manifest, nan_trial_ids=nan_trial_ids, progress=progress, log=log)
    finally:
        store.unlock()


def start_results_dir(
    sweep: Sweep,
    store: ResultsDir,
    *,
    sweep_text: str | None = None,
    sweep_file: str | None = None,
    overrides: dict | None = None,
    argv=None,
    runtime_info: dict | None = None,
    deterministic_cpu: bool = True,
    nan_trial_ids=(),
) -> dict:
    """Write the sweep copy and the start manifest (status ``running``) into a created directory."""
    info = runtime_info or {}
    manifest = {
        "format": 1,
        "name": sweep.name,
        "sweep_hash": sweep.hash,
        "sweep": sweep.resolved,
        "sweep_file": str(Path(sweep_file).resolve()) if sweep_file else None,
        "overrides": overrides or {},
        "seed": sweep.seed,
        "counts": _counts(sweep),
        "versions": package_versions(),
        "git": git_info(),
        "host": platform.node(),
        "device": {k: info.get(k) for k in ("platform", "device_kind", "device_count")},
        "cache_dir": info.get("cache_dir"),
        "xla_flags": info.get("xla_flags"),
        "start_time": now_iso(),
        "argv": list(argv or sys.argv),
        "status": "running",
        "runtime": {"deterministic_cpu": deterministic_cpu, "batch_block": info.get("batch_block")},
        "testing": {"nan_trial_ids": sorted(int(i) for i in nan_trial_ids)},
        "sessions": [_new_session(argv, info)],
    }
    manifest["results_depend_on"] = results_depend_on(info, manifest["versions"])
    if sweep_text is not None:
        atomic_write_bytes(store.sweep_copy, sweep_text.encode())
    store.write_manifest(manifest)
    return manifest


def _load_same(path: Path, manifest: dict) -> Sweep:
    ov = manifest.get("overrides") or {}
    return load_sweep(path, trials=ov.get("trials"), chunk_size=ov.get("chunk_size"))


def resume_sweep(
    out,
    *,
    sweep_file=None,
    runtime: Runtime | None = None,
    argv=None,
    progress: bool = True,
    log=None,
) -> dict:
    """Continue the run in ``out``; refuse if its sweep (stored copy, original file or
    ``sweep_file``) changed since the run started."""
    log = log or _stderr
    store = ResultsDir(out)
    if not store.path.is_dir():
        raise UserError(f"resume: {store.path} is not a directory")
    manifest = store.read_manifest()
    stored = manifest.get("sweep")
    want = manifest.get("sweep_hash")
    if not isinstance(stored, dict) or sweep_hash(stored) != want:
        raise UserError(f"resume: the sweep stored in {store.manifest_path} was modified (hash mismatch)")
    try:
        sweep = sweep_from_dict(stored, source=str(store.manifest_path))
    except SweepError as exc:
        raise UserError([f"resume: the stored sweep no longer validates: {m}" for m in exc.messages]) from None

    def check(path: Path, what: str, required: bool):
        if not path.is_file():
            if required:
                raise UserError(f"resume: sweep file {path} not found")
            return
        try:
            other = _load_same(path, manifest)
        except SweepError as exc:
            raise UserError(
                [
                    f"resume: {what} {path} changed since the run started and no longer validates: {m}"
                    for m in exc.messages
                ]
            ) from None
        if other.hash != want:
            diff = _diff_resolved(sweep.resolved, other.resolved)
            raise UserError(
                f"resume: {what} {path} changed since the run started (hash {want[:12]} -> {other.hash[:12]}: "
                + ", ".join(diff[:6])
                + (", ..." if len(diff) > 6 else "")
                + f"); restore it, or start a new run with `segwalk run {path} --out NEW_DIR`"
            )

    if sweep_file is not None:
        check(Path(sweep_file), "sweep file", True)
    check(store.sweep_copy, "stored sweep copy", False)
    if sweep_file is None and manifest.get("sweep_file"):
        check(Path(manifest["sweep_file"]), "sweep file", False)
    if manifest.get("status") == "complete" and store.trials_path.is_file():
        log(f"{store.path}: sweep already complete; nothing to resume")
        return {"status": "already complete", "path": str(store.path), **manifest.get("results", {})}
    store.lock()
    try:
        runtime = runtime or Runtime(deterministic_cpu=manifest.get("runtime", {}).get("deterministic_cpu", True))
        info = configure_runtime(runtime, log=log)
        # Keep the sub-batch sizes the run started with, unless the platform changed.
        same_platform = (manifest.get("device") or {}).get("platform") == info.get("platform")
        kept = (manifest.get("runtime") or {}).get("batch_block") if same_platform else None
        info["batch_block"] = batch_blocks(sweep, info.get("platform"), kept)
        before = manifest.get("results_depend_on")
        now = results_depend_on(info, package_versions())
        if before is not None and now != before:
            changed = ", ".join(k for k in now if now.get(k) != before.get(k))
            log(
                f"warning: this session differs from the run's first in {changed}; trials simulated now may "
                "differ in the last bits from a run without interruption (recorded in the manifest's sessions)"
            )
        info["results_depend_on"] = now
        store.repair_ledger()
        _clean_temp_files(store)
        for d in (store.chunks_dir, store.phasers_dir, store.timeseries_dir):
            d.mkdir(exist_ok=True)
        manifest["status"] = "running"
        manifest.setdefault("sessions", []).append(_new_session(argv, info))
        store.write_manifest(manifest)
        nan_ids = manifest.get("testing", {}).get("nan_trial_ids", [])
        done = len(store.done_chunks())
        log(f"resuming {sweep.name!r}: {done} of {len(sweep.chunks())} chunks done")
        return _execute(sweep, store, manifest, nan_trial_ids=nan_ids, progress=progress, log=log)
    finally:
        store.unlock()


# ---------------------------------------------------------------------------------------------
# Status.


def _fmt_s(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


def status(out) -> dict:
    """Progress of the results directory ``out`` from its manifest and ledger."""
    store = ResultsDir(out)
    if not store.path.is_dir():
        raise UserError(f"status: {store.path} is not a directory")
    manifest = store.read_manifest()
    counts = manifest.get("counts", {})
    done = store.done_chunks()
    entries = sorted(done.values(), key=lambda e: e.get("t", 0))
    total_chunks = int(counts.get("chunks", 0))
    total_trials = int(counts.get("trials", 0))
    done_trials = sum(int(e.get("trials", 0)) for e in entries)
    info = {
        "name": manifest.get("name"),
        "sweep_hash": manifest.get("sweep_hash"),
        "status": manifest.get("status"),
        "chunks_done": len(entries),
        "chunks_total": total_chunks,
        "trials_done": done_trials,
        "trials_total": total_trials,
        "diverged": sum(int(e.get("diverged", 0)) for e in entries),
        "fell": sum(int(e.get("fell", 0)) for e in entries),
        "eta_s": None,
        "rate_chunks_per_s": None,
    }
    # Rate from the ledger timestamps of the latest session (compile time excluded: the first
    # chunk's own duration is not counted).
    if entries:
        last_session = entries[-1].get("session")
        same = [e for e in entries if e.get("session") == last_session]
        if len(same) >= 2:
            span = same[-1]["t"] - same[0]["t"]
            if span > 0:
                info["rate_chunks_per_s"] = (len(same) - 1) / span
        elif same and same[0].get("wall_s"):
            info["rate_chunks_per_s"] = 1.0 / max(same[0]["wall_s"], 1e-9)
    remaining = total_chunks - len(entries)
    if info["status"] != "complete" and remaining > 0 and info["rate_chunks_per_s"]:
        info["eta_s"] = remaining / info["rate_chunks_per_s"]
    if manifest.get("status") == "running" and remaining > 0:
        info["running_now"] = _lock_held(store)
    return info


def _lock_held(store: ResultsDir) -> bool:
    import fcntl

    try:
        fd = os.open(store.path / ".lock", os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)


def format_status(info: dict) -> str:
    state = info["status"]
    if state == "running" and info.get("running_now") is False:
        state = "interrupted (continue with `segwalk resume DIR`)"
    lines = [
        f"sweep {info['name']!r} (hash {str(info['sweep_hash'])[:12]}): {state}",
        f"  chunks {info['chunks_done']}/{info['chunks_total']}, trials {info['trials_done']}/{info['trials_total']}",
        f"  diverged {info['diverged']}, fell {info['fell']}",
    ]
    if info.get("eta_s") is not None:
        rate = info["rate_chunks_per_s"]
        lines.append(f"  rate {rate * 60:.3g} chunks/min, ETA {_fmt_s(info['eta_s'])}")
    return "\n".join(lines)

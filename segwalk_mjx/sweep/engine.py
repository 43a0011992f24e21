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

With ``Runtime.ray`` (``--ray``) steps 2-4 run on a Ray cluster's workers (``ray_backend``); this
process still writes every file, in the same formats.

Resume first checks every file it will rely on (:func:`check_results`: sizes and sha256 from
the ledger, Phasers parsed) and simulates again the chunks of damaged ones, so a damaged
directory never needs a human to delete files. A signal stops a run at any moment: the session
is recorded as interrupted (``segwalk_mjx.signals`` does it even while the main thread is inside
XLA) and the directory resumes.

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
import math
import os
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from segwalk_mjx.control.params import PARAM_NAMES, ControllerParams
from segwalk_mjx.errors import ChunkError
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
from segwalk_mjx.sweep.store import (
    SWEEP_COPY,
    TRIALS,
    ResultsDir,
    atomic_write_bytes,
    atomic_write_npz,
    atomic_write_parquet,
    check_file,
    file_record,
    now_iso,
)

DEFAULT_CACHE_DIR = "~/.cache/segwalk_mjx/jax"
CPU_DETERMINISM_FLAG = "--xla_cpu_max_isa=AVX"
NOMINAL_ROLL = dims.NOMINAL_STANCE_ROLL  # rad, stance roll of the nominal standing height used by the fall test

_SIMULATORS: dict = {}


# ---------------------------------------------------------------------------------------------
# Runtime (JAX platform, XLA flags, compilation cache).


@dataclasses.dataclass
class Runtime:
    device: str | None = None  # "cpu" | "gpu" | None (JAX's choice)
    cache_dir: str | None = None  # None: $SEGWALK_CACHE_DIR or DEFAULT_CACHE_DIR
    use_cache: bool = True
    deterministic_cpu: bool = True
    devices: str | None = None  # "all" or a count: whole chunks run on that many devices at once, one each
    ray: str | None = None  # Ray cluster address ("auto": Ray's usual rules): chunks run there


GPU_PLATFORMS = ("gpu", "cuda", "rocm")


def runtime_record(rt: Runtime, info: dict) -> dict:
    """The runtime settings of a session as ``resume`` restores them (``Runtime`` fields).

    The device kind JAX actually used is recorded (not only the one asked for), and the cache
    directory as resolved, so a resume in another shell or on another machine runs alike or
    fails loudly (no GPU: a one-line error naming ``--device``).
    """
    used = info.get("platform")
    device = rt.device or (None if used is None else ("gpu" if used in GPU_PLATFORMS else "cpu"))
    return {
        "device": device,
        "devices": rt.devices,
        "cache_dir": info.get("cache_dir") or rt.cache_dir,
        "use_cache": rt.use_cache,
        "deterministic_cpu": rt.deterministic_cpu,
    }


def recorded_runtime(manifest: dict) -> Runtime:
    """The runtime of the latest session that recorded its settings (``runtime_record``).

    Manifests of older versions record no settings: the device kind, cache directory, CPU math
    and device count are then read from the manifest's ``device``, ``cache_dir``, ``runtime``
    and the last session's ``devices_used``.
    """
    for session in reversed(manifest.get("sessions") or []):
        if isinstance(session.get("runtime_settings"), dict):
            known = {f.name for f in dataclasses.fields(Runtime)}
            return Runtime(**{k: v for k, v in session["runtime_settings"].items() if k in known})
    used = (manifest.get("device") or {}).get("platform")
    sessions = manifest.get("sessions") or [{}]
    n_dev = int(sessions[-1].get("devices_used") or 1)
    cache_dir = manifest.get("cache_dir")
    return Runtime(
        device=None if used is None else ("gpu" if used in GPU_PLATFORMS else "cpu"),
        cache_dir=cache_dir,
        use_cache=cache_dir is not None,
        deterministic_cpu=bool((manifest.get("runtime") or {}).get("deterministic_cpu", True)),
        devices=str(n_dev) if n_dev > 1 else None,
    )


def _backends_initialized(log) -> bool:
    """Whether JAX has started its backends (then XLA flags and the platform can no longer change).

    JAX has no public predicate for this; ``xla_bridge.backends_are_initialized`` is private.
    If it moves, say so and assume JAX has not started (true whenever the CLI calls us).
    """
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError) as exc:
        log(
            f"warning: cannot tell whether JAX has already started ({type(exc).__name__}: {exc}); assuming it "
            "has not, so XLA_FLAGS and --device are applied as if before its start"
        )
        return False


def configure_runtime(rt: Runtime, log=None) -> dict:
    """Apply device, XLA flags and compilation cache before any JAX computation.

    Returns a dict describing the runtime for the manifest. Raises UserError for a requested
    GPU that JAX cannot see.
    """
    log = log or _stderr
    import jax

    info: dict = {}
    initialized = _backends_initialized(log)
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


def _configure_session(runtime: Runtime, sweep: Sweep, log) -> dict:
    """``configure_runtime`` here; with ``runtime.ray`` also connect to the cluster and start its
    workers, whose runtime the manifest then records (they run the trials)."""
    if runtime.ray is None:
        return configure_runtime(runtime, log=log)
    from segwalk_mjx.sweep import ray_backend

    cluster = ray_backend.connect(runtime, sweep.n_chunks(), log)
    return cluster.runtime_info(configure_runtime(ray_backend.driver_runtime(runtime), log=log))


def get_simulator(cfg, batch_block: int | None = None, time_block: int = 0):
    """The process-wide Simulator of ``cfg`` (compiled once per shape, sub-batch and time block)."""
    from segwalk_mjx.sim.simulator import Simulator

    key = (cfg, batch_block, time_block)
    sim = _SIMULATORS.get(key)
    if sim is None:
        sim = _SIMULATORS[key] = Simulator(cfg, batch_block=batch_block, time_block=time_block)
    return sim


# A common time block shorter than this: one compile per trial length instead (each block is a
# dispatch; below a second of simulated time per dispatch the host loop would start to show).
MIN_TIME_BLOCK_S = 1.0


def time_block(sweep: Sweep, n_segments: int) -> int:
    """Observation samples per compiled time block of the ``n_segments`` rollouts of ``sweep``.

    Several trial lengths (e.g. the paper's 20 s, 45 s hill and 70 s stairs) share one compiled
    block of their greatest common length, so a robot compiles once, not once per length
    (compiling costs more than a chunk on a GPU: docs/BENCHMARKS.md). 0 (one compiled rollout of
    the whole length) for a single length or a common block under ``MIN_TIME_BLOCK_S``.
    """
    configs = [sweep.sim_config(n, d) for n, d in sweep.group_keys() if n == n_segments]
    counts = sorted({c.n_samples for c in configs})
    if len(counts) < 2:
        return 0
    block = math.gcd(*counts)
    return block if block * configs[0].sample_dt >= MIN_TIME_BLOCK_S else 0


def time_blocks(sweep: Sweep) -> dict[str, int]:
    """``time_block`` of every segment count of ``sweep`` (manifest keys are strings), for the
    session record: on GPU a trial's last bits may depend on it, as on the batch size."""
    return {str(n): time_block(sweep, n) for n in sweep.groups()}


def group_simulator(sweep: Sweep, group: tuple[int, float], batch_block: int | None):
    """The Simulator that runs the chunks of ``group`` (segment count, duration s): shared by
    every duration of that segment count when they have a common time block."""
    n_segments, duration = group
    block = time_block(sweep, n_segments)
    cfg = sweep.sim_config(n_segments, duration)
    if block:  # the compiled programs do not depend on the duration: one key for all of them
        cfg = dataclasses.replace(cfg, duration=block * cfg.sample_dt)
    return get_simulator(cfg, batch_block, block)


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
        msg = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
        return {"failed": np.array(True), "error": np.array(msg)}, None


# ---------------------------------------------------------------------------------------------
# The run.


class _Run:
    def __init__(
        self, sweep: Sweep, store: ResultsDir, manifest: dict, *, nan_trial_ids, progress, log, overlap=False, rerun=()
    ):
        self.sweep = sweep
        self.rerun = set(rerun)  # chunk ids to simulate again although their files check out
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
        """Load a saved phaser (or failure marker) into ``self.phasers``; False if none saved."""
        from segwalk_mjx.metrics.phaser import Phaser

        if case_id in self.phasers:
            return True
        path = self.store.phaser_path(case_id)
        if not path.is_file() or self.store.check_phaser(case_id) is not None:
            return False
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception:  # damaged after the check: refit as if missing
            return False
        if bool(data.get("failed", False)):
            self.phasers[case_id] = None
            self.failed_cases.add(case_id)
        else:
            self.phasers[case_id] = Phaser.from_dict(data)
        return True

    def fit_phaser(self, case_id: int, trial_obs: list[dict]):
        arrays, phaser = fit_phaser_arrays(trial_obs, self.sweep.metrics["phaser_order"])
        self.save_phaser(case_id, arrays, phaser)

    def save_phaser(self, case_id: int, arrays: dict, phaser=None):
        """Write a fitted Phaser (or the failure marker) before any row uses it, then use it."""
        atomic_write_npz(self.store.phaser_path(case_id), arrays)
        self.use_phaser(case_id, arrays, phaser)

    def use_phaser(self, case_id: int, arrays: dict, phaser=None):
        """Use the Phaser ``arrays`` (``fit_phaser_arrays`` output) for this case's rows."""
        from segwalk_mjx.metrics.phaser import Phaser

        if not bool(arrays.get("failed", False)):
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
        case = self.sweep.cases[int(ids[0]) // self.sweep.trials]  # a batch holds one group's trials
        n_samples = self.sweep.sim_config(case.n_segments, case.duration_s).n_samples
        keys = trial_keys(self.sweep.seed, padded)
        return sim.launch(keys, params, codes, nan_mask=nan_mask, devices=devices, n_samples=n_samples)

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
    def summarize(self, chunk_ids: np.ndarray, obs: dict, chunk_id: int | None = None):
        """Rows of the trials ``chunk_ids`` (one chunk). A metric that raises stops the run with a
        ``ChunkError`` naming the chunk and the case: no NaN rows, and the chunk stays pending."""
        import pandas as pd

        from segwalk_mjx.metrics.gait import SUMMARY_KEYS, summarize_batch

        sweep = self.sweep
        n = int(obs["seg_pos"].shape[2])
        cases = sweep.case_of(chunk_ids)
        metrics = {k: np.full(len(chunk_ids), np.nan) for k in SUMMARY_KEYS}
        metrics["fell"] = np.zeros(len(chunk_ids), bool)
        metrics["diverged"] = np.zeros(len(chunk_ids), bool)
        phase_ok = np.ones(len(chunk_ids), bool)
        for case_id in np.unique(cases):
            idx = np.flatnonzero(cases == case_id)
            phaser = self.phasers[int(case_id)]
            if phaser is None:
                phase_ok[idx] = False
            sub = _slice_obs(obs, idx)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # NaN windows of diverged trials
                    res = summarize_batch(
                        sub,
                        phaser if phaser is not None else _NaNPhaser(),
                        nominal_height=self.nominal_height,
                        body_length=n * dims.SEGMENT_SPACING,
                        **self.summary_options,
                    )
            except Exception as exc:
                first = str(exc).splitlines()[0][:300] if str(exc) else ""
                ids = chunk_ids[idx]
                raise ChunkError(
                    f"metrics of chunk {chunk_id} failed for {sweep.cases[int(case_id)].describe()} "
                    f"(trials {int(ids.min())}..{int(ids.max())}): {type(exc).__name__}: {first}; the chunk is not "
                    f"saved, and `segwalk resume {self.store.path}` runs it again"
                ) from exc
            for k in SUMMARY_KEYS:
                metrics[k][idx] = res[k]
        table = sweep.trial_table(chunk_ids)
        table.update(sweep.trial_params(chunk_ids))
        diverged = np.asarray(obs["diverged"], bool) | metrics["diverged"].astype(bool)
        for k in SUMMARY_KEYS:
            if k not in ("diverged", "fell"):
                table[k] = metrics[k].astype(np.float64)
        table["diverged"] = diverged
        table["diverged_step"] = np.asarray(obs["diverged_step"], np.int64)
        table["fell"] = metrics["fell"].astype(bool) & ~diverged
        # Whole traversals: the body centroid ends past the last point the terrain's feature can
        # reach (terrains without a feature count as traversed).
        centroid_x = np.asarray(obs["seg_pos"][:, :, :, 0], np.float64).mean(axis=-1)  # (B, T) m
        table["progress_m"] = centroid_x[:, -1] - centroid_x[:, 0]
        from segwalk_mjx.terrain.kinds import feature_end

        ends = np.array([feature_end(t) for t in table["terrain"]], np.float64)
        table["traversed"] = np.where(np.isnan(ends), True, centroid_x[:, -1] > ends) & ~diverged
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
            "t": round(time.time(), 3),
            "wall_s": round(time.time() - t0, 3),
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


def _finalize(sweep: Sweep, store: ResultsDir):
    import pandas as pd

    frames = []
    for c in sweep.chunks():
        path = store.chunk_path(c.chunk_id)
        try:
            frames.append(pd.read_parquet(path))
        except Exception as exc:  # damaged since it was checked: the next resume re-runs it
            raise UserError(
                f"{path} became unreadable during the run ({type(exc).__name__}); "
                f"`segwalk resume {store.path}` re-runs its chunk"
            ) from None
    df = pd.concat(frames, ignore_index=True).sort_values("trial_id", kind="stable").reset_index(drop=True)
    ids = df["trial_id"].to_numpy()
    if len(ids) != sweep.n_trials or not np.array_equal(ids, np.arange(sweep.n_trials)):
        raise RuntimeError(
            f"results in {store.path} are inconsistent: {len(ids)} rows for {sweep.n_trials} trials "
            f"({len(ids) - len(np.unique(ids))} duplicate trial ids)"
        )
    record = atomic_write_parquet(store.trials_path, df)
    return df, record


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
        "chunks": sweep.n_chunks(),
        "groups": sweep.groups(),
        "chunk_size": sweep.chunk_size,
    }


def _execute(sweep: Sweep, store: ResultsDir, manifest: dict, *, nan_trial_ids, progress, log, rerun=()) -> dict:
    session = manifest["sessions"][-1]
    t0 = time.time()
    overlap = (session.get("platform") or "cpu").lower() != "cpu"
    if os.environ.get("SEGWALK_OVERLAP") in ("0", "1"):
        overlap = os.environ["SEGWALK_OVERLAP"] == "1"
    session["overlap"] = overlap

    with _recorded(session, store, manifest, t0):
        run_class = _Run
        if session.get("ray"):
            from segwalk_mjx.sweep.ray_backend import RayRun as run_class
        run = run_class(
            sweep,
            store,
            manifest,
            nan_trial_ids=nan_trial_ids,
            progress=progress,
            log=log,
            overlap=overlap,
            rerun=rerun,
        )
        run.run()
        df, table_record = _finalize(sweep, store)
        # Count failed phasers of cases finished in earlier sessions too.
        for case in sweep.cases:
            if case.case_id not in run.phasers:
                run.load_phaser(case.case_id)
        failed = sorted(run.failed_cases)
        results = {
            "trials": int(len(df)),
            "diverged": int(df["diverged"].sum()),
            "fell": int(df["fell"].sum()),
            "locked": int(np.isfinite(df["lock_time_periods"]).sum()),
            "phase_failed_cases": len(failed),
            "table": table_record,  # size and sha256 of trials.parquet, checked when it is read
        }
        session.update(end_time=now_iso(), wall_s=round(time.time() - t0, 3), status="complete")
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
    return {
        "start_time": now_iso(),
        "start_epoch": round(time.time(), 3),  # for status's rate
        "argv": list(argv or sys.argv),
        "pid": os.getpid(),
        **(runtime_info or {}),
    }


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
        if m.get("status") == "complete":
            why = store.check_table(m, deep=False)
            if why is None:
                return {"status": "already complete", "path": str(p), **m.get("results", {})}
            raise UserError(
                f"--out {p} holds this sweep's results, but {store.trials_path.name} is damaged ({why}); "
                f"repair it with `segwalk resume {p}`"
            )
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
    info = _configure_session(runtime, sweep, log)  # before creating anything: a missing GPU leaves no trace
    info["batch_block"] = batch_blocks(sweep, info.get("platform"))
    info["time_block"] = time_blocks(sweep)
    info["runtime_settings"] = runtime_record(runtime, info)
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
    if info.get("ray"):  # kept by resume
        manifest["runtime"]["ray"] = info["ray"]["address"]
    manifest["results_depend_on"] = results_depend_on(info, manifest["versions"])
    if sweep_text is not None:
        # The text is kept in the manifest too, so a damaged copy can be restored by resume.
        manifest["sweep_copy"] = atomic_write_bytes(store.sweep_copy, sweep_text.encode())
        manifest["sweep_text"] = sweep_text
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
    runtime_overrides: dict | None = None,
    argv=None,
    progress: bool = True,
    log=None,
    use_ray: str | bool | None = None,
) -> dict:
    """Continue the run in ``out``; refuse if its sweep (stored copy, original file or
    ``sweep_file``) changed since the run started.

    ``runtime``: run with exactly these settings. Without it the run's recorded settings are
    kept (``recorded_runtime``: device, devices, cache, CPU math), with ``runtime_overrides``
    (``Runtime`` field -> value, e.g. the options given to ``segwalk resume``) applied on top.
    The sub-batch sizes are kept whenever the platform is the same.
    ``use_ray``: a Ray cluster address for this session; None keeps the run's (the manifest's
    ``runtime.ray``, absent for a local run); False runs in this process.
    """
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
    if _copy_restorable(manifest):  # compared byte for byte below, restored if damaged
        copy_damage = check_file(store.sweep_copy, manifest["sweep_copy"], deep=True)
    else:  # results of an older version: the copy must still load as the same sweep
        check(store.sweep_copy, "stored sweep copy", False)
        copy_damage = None
    if sweep_file is None and manifest.get("sweep_file"):
        check(Path(manifest["sweep_file"]), "sweep file", False)
    if manifest.get("status") == "complete":
        rerun, damaged = check_results(sweep, store, manifest)
        if not damaged and copy_damage is None:
            log(f"{store.path}: sweep already complete; nothing to resume")
            return {"status": "already complete", "path": str(store.path), **manifest.get("results", {})}
    store.check_writable("resume")
    store.lock()
    try:
        rerun, damaged = check_results(sweep, store, manifest)
        if copy_damage is not None:
            damaged[SWEEP_COPY] = copy_damage
        for rel, why in damaged.items():
            log(f"damaged: {store.path / rel}: {why}; {_repair_text(rel)}")
        if copy_damage is not None:
            atomic_write_bytes(store.sweep_copy, manifest["sweep_text"].encode())
        store.repair_ledger()
        _clean_temp_files(store)
        for d in (store.chunks_dir, store.phasers_dir, store.timeseries_dir):
            d.mkdir(exist_ok=True)
        if runtime is None:
            known = {f.name for f in dataclasses.fields(Runtime)}
            unknown = sorted(set(runtime_overrides or {}) - known)
            if unknown:
                raise ValueError(f"runtime_overrides: unknown Runtime fields {unknown}")
            runtime = dataclasses.replace(recorded_runtime(manifest), **(runtime_overrides or {}))
        # The session is on record before JAX starts, so a stop at any moment is recorded.
        session = _new_session(argv, {})
        manifest["status"] = "running"
        manifest.setdefault("sessions", []).append(session)
        if damaged:
            session["damaged"] = [f"{rel}: {why}" for rel, why in damaged.items()]
        store.write_manifest(manifest)
        with _recorded(session, store, manifest):  # JAX's start, and anything before _execute
            address = (manifest.get("runtime") or {}).get("ray") if use_ray is None else (use_ray or None)
            runtime = dataclasses.replace(runtime, ray=address)
            if address and use_ray is None:
                log(f"the run used Ray: resuming on --ray {address} (--local resumes in this process)")
            info = _configure_session(runtime, sweep, log)
            info["runtime_settings"] = runtime_record(runtime, info)
            if use_ray is not None:  # the latest explicit choice is what a later plain resume keeps
                manifest.setdefault("runtime", {})["ray"] = address
            # Keep the sub-batch sizes the run started with, unless the platform changed.
            same_platform = (manifest.get("device") or {}).get("platform") == info.get("platform")
            kept = (manifest.get("runtime") or {}).get("batch_block") if same_platform else None
            info["batch_block"] = batch_blocks(sweep, info.get("platform"), kept)
            info["time_block"] = time_blocks(sweep)
            before = manifest.get("results_depend_on")
            now = results_depend_on(info, package_versions())
            if before is not None and now != before:
                changed = ", ".join(k for k in now if now.get(k) != before.get(k))
                log(
                    f"warning: this session differs from the run's first in {changed}; trials simulated now may "
                    "differ in the last bits from a run without interruption (recorded in the manifest's sessions)"
                )
            info["results_depend_on"] = now
            session.update(info)
            store.write_manifest(manifest)
            nan_ids = manifest.get("testing", {}).get("nan_trial_ids", [])
            done = len(set(store.done_chunks()) - rerun)
            log(f"resuming {sweep.name!r}: {done} of {sweep.n_chunks()} chunks done")
            return _execute(sweep, store, manifest, nan_trial_ids=nan_ids, progress=progress, log=log, rerun=rerun)
    finally:
        store.unlock()


@contextlib.contextmanager
def _recorded(session: dict, store: ResultsDir, manifest: dict, t0: float | None = None):
    """Record in ``session`` how the block ended if it raised: failed, or interrupted (with the
    signal), also when the signal watcher stops the process while the main thread is in XLA."""
    from segwalk_mjx import signals

    t0 = time.time() if t0 is None else t0

    def stopped(status: str, signum: int | None = None):
        session.update(end_time=now_iso(), wall_s=round(time.time() - t0, 3), status=status)
        if signum is not None:
            session["signal"] = signals.describe(signum)
        with contextlib.suppress(Exception):
            store.write_manifest(manifest)

    handle = signals.on_stop(lambda signum: stopped("interrupted", signum))
    try:
        yield
    except BaseException as exc:
        if not isinstance(exc, Exception):
            signals.acknowledge()  # we are stopping: do not raise it again
        stopped("failed" if isinstance(exc, Exception) else "interrupted", getattr(exc, "signum", None))
        raise
    finally:
        signals.remove(handle)


def check_results(sweep: Sweep, store: ResultsDir, manifest: dict) -> tuple[set[int], dict[str, str]]:
    """Check every file of ``store`` that later work reads, down to the checksums.

    Returns (chunk ids to simulate again, damaged file -> problem). A chunk is simulated again
    when its table or a time series of it is damaged, or when it holds the calibration block of
    a case whose Phaser is damaged or missing although rows of the case are done (the refit
    from the same trials gives the same Phaser). A damaged ``trials.parquet`` needs no chunk:
    it is rebuilt from the chunk tables.
    """
    chunks = sweep.chunks()
    keep = sweep.output["timeseries_trials"]

    def expected(entry):  # ledger lines of older versions list no time series
        cid = int(entry["chunk"])
        if not 0 <= cid < len(chunks):
            return []
        ids = chunks[cid].trial_ids
        first = np.array([sweep.cases[int(c)].first_trial for c in sweep.case_of(ids)], dtype=np.int64)
        return [store.relative(store.timeseries_path(int(t))) for t in ids[ids - first < keep]]

    check = store.check_done(deep=True, expected=expected)
    rerun = set(check.rerun)
    damaged = dict(check.damaged)
    cases_done = set()
    for cid in check.done:
        if 0 <= cid < len(chunks):
            cases_done.update(int(c) for c in np.unique(sweep.case_of(chunks[cid].trial_ids)))
    bad_cases = []
    for c in sorted(cases_done):
        rel = store.relative(store.phaser_path(c))
        why = check.phasers.get(c) or store.check_phaser(c) or (None if store.phaser_path(c).is_file() else "missing")
        if why is not None:
            damaged[rel] = why
            bad_cases.append(c)
    if bad_cases:
        calib = set(np.concatenate([sweep.calibration_ids(sweep.cases[c]) for c in bad_cases]).tolist())
        rerun.update(ch.chunk_id for ch in chunks if calib.intersection(ch.trial_ids.tolist()))
    if manifest.get("status") == "complete":
        why = store.check_table(manifest, deep=True)
        if why is not None:
            damaged[store.relative(store.trials_path)] = why
    return rerun, damaged


def _copy_restorable(manifest: dict) -> bool:
    rec, text = manifest.get("sweep_copy"), manifest.get("sweep_text")
    return isinstance(rec, dict) and isinstance(text, str) and file_record(text.encode()) == rec


def _repair_text(rel: str) -> str:
    if rel == SWEEP_COPY:
        return "restoring it from manifest.json"
    if rel == TRIALS:
        return "rebuilding it from the chunk tables"
    if rel.startswith("phasers/"):
        return "re-running the chunks of its calibration trials to fit it again"
    return "re-running its chunk"


# ---------------------------------------------------------------------------------------------
# Status.


def _fmt_s(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


def _session_start(session: dict) -> float | None:
    if session.get("start_epoch") is not None:
        return float(session["start_epoch"])
    try:  # older manifests: second resolution is enough for a rate
        return time.mktime(time.strptime(session["start_time"], "%Y-%m-%dT%H:%M:%S%z"))
    except (KeyError, TypeError, ValueError):
        return None


def status(out) -> dict:
    """Progress of the results directory ``out``: its manifest, ledger and a check of its files.

    ``state``: running (a process holds the lock), interrupted, complete, or damaged (complete,
    but a file is damaged: resume repairs it). ``damaged`` maps each damaged file to its problem
    (sizes are compared here; resume also compares checksums). The rate is that of the latest
    session, over its whole wall time so far (compile included, so it errs low at first); an ETA
    is given only while a process is running.
    """
    store = ResultsDir(out)
    if not store.path.is_dir():
        raise UserError(f"status: {store.path} is not a directory")
    manifest = store.read_manifest()
    counts = manifest.get("counts", {})
    check = store.check_done(deep=False)
    entries = list(check.done.values())
    total_chunks = int(counts.get("chunks", 0))
    total_trials = int(counts.get("trials", 0))
    damaged = dict(check.damaged)
    if _copy_restorable(manifest):
        why = check_file(store.sweep_copy, manifest["sweep_copy"], deep=False)
        if why is not None:
            damaged[SWEEP_COPY] = why
    complete = manifest.get("status") == "complete"
    if complete:
        why = store.check_table(manifest, deep=False)
        if why is not None:
            damaged[store.relative(store.trials_path)] = why
    running_now = _lock_held(store)
    if running_now:
        state = "running"
    elif complete:
        state = "damaged" if damaged else "complete"
    else:
        state = "interrupted"
    info = {
        "path": str(store.path),
        "name": manifest.get("name"),
        "sweep_hash": manifest.get("sweep_hash"),
        "status": manifest.get("status"),
        "state": state,
        "running_now": running_now,
        "chunks_done": len(entries),
        "chunks_total": total_chunks,
        "trials_done": sum(int(e.get("trials", 0)) for e in entries),
        "trials_total": total_trials,
        "diverged": sum(int(e.get("diverged", 0)) for e in entries),
        "fell": sum(int(e.get("fell", 0)) for e in entries),
        "damaged": damaged,
        "session": None,
        "rate_chunks_per_s": None,
        "eta_s": None,
    }
    sessions = manifest.get("sessions") or []
    ledger = store.read_ledger()
    # The session to take the rate from: the current one while running, else the last that did work.
    pick = len(sessions) - 1
    if not running_now:
        worked = [int(e["session"]) for e in ledger if isinstance(e.get("session"), int)]
        pick = max(worked) if worked else pick
    if 0 <= pick < len(sessions):
        start = _session_start(sessions[pick])
        mine = [e for e in ledger if e.get("session") == pick and isinstance(e.get("t"), (int, float))]
        end = time.time() if running_now and pick == len(sessions) - 1 else max((e["t"] for e in mine), default=None)
        info["session"] = {
            "index": pick,
            "start_time": sessions[pick].get("start_time"),
            "chunks": len(mine),
            "wall_s": round(end - start, 3) if start is not None and end is not None else None,
        }
        if mine and start is not None:
            span = max(e["t"] for e in mine) - start
            if span > 0:
                info["rate_chunks_per_s"] = len(mine) / span
    remaining = total_chunks - len(entries)
    if running_now and remaining > 0 and info["rate_chunks_per_s"]:
        # Time since the last chunk already counts towards the next one.
        since = time.time() - max(e["t"] for e in mine)
        info["eta_s"] = max(remaining / info["rate_chunks_per_s"] - since, 0.0)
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
    path = info.get("path", "DIR")
    state = info["state"]
    text = {
        "interrupted": f"interrupted (continue with `segwalk resume {path}`)",
        "damaged": f"complete but damaged (`segwalk resume {path}` repairs it)",
    }.get(state, state)
    lines = [
        f"sweep {info['name']!r} (hash {str(info['sweep_hash'])[:12]}): {text}",
        f"  chunks {info['chunks_done']}/{info['chunks_total']}, trials {info['trials_done']}/{info['trials_total']}",
        f"  diverged {info['diverged']}, fell {info['fell']}",
    ]
    for rel, why in info.get("damaged", {}).items():
        lines.append(f"  damaged: {rel}: {why}; `segwalk resume {path}` re-runs or rebuilds it")
    sess, rate = info.get("session"), info.get("rate_chunks_per_s")
    if state == "running":
        if rate:
            eta = f", ETA {_fmt_s(info['eta_s'])}" if info.get("eta_s") is not None else ""
            lines.append(f"  rate {rate * 60:.3g} chunks/min since this session started (compile included){eta}")
        elif sess and sess.get("wall_s") is not None:
            lines.append(f"  no chunk finished yet in this session (started {_fmt_s(sess['wall_s'])} ago)")
    elif sess and sess["chunks"] and rate:
        lines.append(
            f"  last session: {sess['chunks']} chunks in {_fmt_s(sess['wall_s'])} ({rate * 60:.3g} chunks/min)"
        )
    return "\n".join(lines)

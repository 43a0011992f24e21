"""Chunks on a Ray cluster: ``segwalk run SWEEP.toml --out DIR --ray [ADDRESS]``.

The driver (the ``segwalk`` process) keeps everything that touches the results directory: the
lock, the manifest, the ledger, chunk tables, time series and Phaser files are written by it
exactly as in a local run (``_Run.record_chunk``, ``_Run.save_phaser``), so ``status``,
``resume`` and ``report`` do not know Ray was involved. The cluster only computes.

Workers: one :class:`ChunkWorker` actor per GPU of the cluster (per CPU on a cluster without
GPUs). An actor is a long-lived process, so the simulators it builds stay compiled in it
(``group_simulator``'s process-wide cache): each worker compiles once per robot shape, however
many chunks it runs. Plain Ray tasks would not give that: a GPU task's process exits after one
call by default, and which process runs a task is Ray's choice. The workers also use the JAX
persistent compilation cache (``--cache-dir`` or the worker's ``$SEGWALK_CACHE_DIR``); on storage
the nodes share, a restarted worker loads the compiled code instead of compiling again.

Per chunk the driver sends the chunk id and the Phasers of its cases; the worker simulates,
summarises and returns the rows and kept time series. Calibration is the local path's,
computed where the data is:

- a case whose calibration block lies in one chunk: that chunk's worker fits the Phaser from
  the block's trials (``fit_phaser_arrays``, as the local path does) and returns it with the
  rows; the driver saves it before writing the rows;
- a block spread over several chunks (``chunk_size`` smaller than the block): those chunks
  return their observations and the driver fits and summarises them, as ``_Run.run_group``;
- a block whose chunks are done but whose Phaser file is gone: one worker simulates the block
  again (``_Run.calibration_phasers``).

Chunks that need a Phaser still being fitted wait for it. Every trial is simulated by the same
code on the same chunk layout, so ``trials.parquet`` equals the single-process table (on CPU;
on GPU as far as the workers' device kinds match, which the manifest records).

Faults: a worker process that dies mid-chunk is restarted by Ray and the call retried
(``CALL_RETRIES``); when Ray gives up, the driver starts a new worker and submits the chunk
again (``RESUBMITS``). A dead driver loses the chunks in flight: ``segwalk resume DIR --ray``.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time

import numpy as np

from segwalk_mjx.errors import ChunkError, UserError
from segwalk_mjx.sweep.runner import _Run, fit_phaser_arrays
from segwalk_mjx.sweep.runtime import Runtime, configure_runtime, group_simulator, package_versions
from segwalk_mjx.sweep.store import phaser_failure_arrays

# What a trial's numbers depend on, besides the device: these must match on driver and workers.
LIBRARIES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "scipy")

RAY_MISSING = '--ray: Ray is not installed; pip install "segwalk_mjx[ray]"'
CALL_RETRIES = 3  # restarts of a dead worker, and retries of the call it was running
RESUBMITS = 2  # further tries of a chunk on a new worker once Ray gave up
START_TIMEOUT_S = float(os.environ.get("SEGWALK_RAY_START_TIMEOUT", 600))  # a busy cluster may queue workers

_CLUSTER = None  # the Cluster of the run in progress (RayRun uses it)


def import_ray():
    try:
        import ray
    except ImportError:
        raise UserError(RAY_MISSING) from None
    return ray


# ---------------------------------------------------------------------------------------------
# Worker side.


class _WorkerRun(_Run):
    """The engine's per-chunk steps without a results directory; warnings go back to the driver."""

    def __init__(self, sweep, nan_trial_ids, batch_block: dict):
        manifest = {"sessions": [{"batch_block": batch_block}]}
        super().__init__(sweep, None, manifest, nan_trial_ids=nan_trial_ids, progress=False, log=None)
        self.notes: list[tuple[str, str]] = []

    def warn_once(self, key: str, msg: str):
        self.notes.append((key, msg))

    def reset(self):
        self.phasers.clear()
        self.failed_cases.clear()
        self.notes = []


class ChunkWorker:
    """A Ray actor: one device, its simulators compiled once per robot shape."""

    def __init__(self, runtime_kw: dict):
        self.messages: list[str] = []
        self.info = configure_runtime(Runtime(**runtime_kw), log=self.messages.append)
        self.runs: dict[str, _WorkerRun] = {}

    def describe(self) -> dict:
        import platform

        import ray

        return {
            **self.info,
            "pid": os.getpid(),
            "node": ray.util.get_node_ip_address(),
            "host": platform.node(),
            "versions": package_versions(),
            "messages": self.messages,
        }

    def _run_of(self, job: dict) -> _WorkerRun:
        from segwalk_mjx.sweep.config import sweep_from_dict

        run = self.runs.get(job["sweep_hash"])
        if run is None:
            sweep = sweep_from_dict(job["sweep"], source="ray job")
            run = self.runs[job["sweep_hash"]] = _WorkerRun(sweep, job["nan_trial_ids"], job["batch_block"])
        run.reset()
        return run

    @staticmethod
    def _sim(run: _WorkerRun, group):
        return group_simulator(run.sweep, group, run.batch_block.get(str(group[0])))

    def run_chunk(self, job: dict, chunk_id: int, phasers: dict, fit_cases: list[int], raw: bool) -> dict:
        """Simulate chunk ``chunk_id``. ``raw``: return its observations (the driver summarises);
        else fit the Phasers of ``fit_cases`` from this chunk's trials, use ``phasers`` for the
        other cases, and return rows, kept time series and the fitted Phasers."""
        run = self._run_of(job)
        sweep = run.sweep
        chunk = sweep.chunks()[chunk_id]
        t0 = time.time()
        obs = run.simulate(self._sim(run, chunk.group), chunk.trial_ids)
        out = {"sim_s": time.time() - t0, "pid": os.getpid()}
        if raw:
            return {**out, "obs": obs}
        index = {int(t): i for i, t in enumerate(chunk.trial_ids)}
        fitted = {}
        for c in fit_cases:
            block = [run.trial_obs(obs, index[int(t)]) for t in sweep.calibration_ids(sweep.cases[c])]
            fitted[c], phaser = fit_phaser_arrays(block, sweep.metrics["phaser_order"])
            run.use_phaser(c, fitted[c], phaser)
        for c, arrays in phasers.items():
            run.use_phaser(c, arrays)
        frame = run.summarize(chunk.trial_ids, obs, chunk.chunk_id)
        series = run.timeseries_arrays(chunk.trial_ids, obs)
        return {
            **out,
            "frame": frame,
            "series": series,
            "phasers": fitted,
            "notes": run.notes,
        }

    def calibrate(self, job: dict, group, case_ids: list[int]) -> dict:
        """Phasers of ``case_ids`` from their calibration trials simulated again."""
        run = self._run_of(job)
        return {c: arrays for c, (arrays, _) in run.calibration_phasers(self._sim(run, group), case_ids).items()}


# ---------------------------------------------------------------------------------------------
# Driver side.


class Cluster:
    """The connection to a Ray cluster and its ChunkWorker actors."""

    def __init__(self, address: str, runtime: Runtime, max_workers: int, log):
        ray = import_ray()
        self.ray = ray
        self.address = address
        self.log = log
        if runtime.devices is not None:
            raise UserError("--devices cannot be combined with --ray (each Ray worker takes one device)")
        self._connect(None if address == "auto" else address)
        resources = ray.cluster_resources()
        gpus, cpus = int(resources.get("GPU", 0)), int(resources.get("CPU", 0))
        if runtime.device == "gpu" and gpus == 0:
            raise UserError(f"--device gpu --ray {address}: the Ray cluster offers no GPU ({cpus} CPUs)")
        self.resource = "GPU" if gpus and runtime.device != "cpu" else "CPU"
        slots = gpus if self.resource == "GPU" else cpus
        if slots < 1:
            raise UserError(f"--ray {address}: the Ray cluster offers no GPU or CPU to run chunks on yet")
        self.runtime_kw = {
            "device": self.resource.lower(),
            "cache_dir": runtime.cache_dir,
            "use_cache": runtime.use_cache,
            "deterministic_cpu": runtime.deterministic_cpu,
        }
        ask = {"num_gpus": 1} if self.resource == "GPU" else {"num_cpus": 1}
        self.actor_class = ray.remote(max_restarts=CALL_RETRIES, max_task_retries=CALL_RETRIES, **ask)(ChunkWorker)
        self.actors = [self.new_actor() for _ in range(max(1, min(slots, max_workers)))]
        try:
            self.workers = ray.get([a.describe.remote() for a in self.actors], timeout=START_TIMEOUT_S)
        except ray.exceptions.GetTimeoutError:
            self.close()
            raise UserError(
                f"--ray {address}: {len(self.actors)} worker(s) asking one {self.resource} each did not start "
                f"within {START_TIMEOUT_S:.0f} s (is the cluster busy? $SEGWALK_RAY_START_TIMEOUT sets the wait)"
            ) from None
        for w in self.workers:
            for m in w.pop("messages"):
                log(f"ray worker {w['host']}:{w['pid']}: {m}")

    def _connect(self, address: str | None):
        import signal

        ray = self.ray
        if address is not None:
            _check_reachable(address)
        # ray.init sets its own SIGTERM handler; the CLI's (signals.py) must stay in charge.
        saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        # Workers run this driver's segwalk_mjx (shipped with the job), so they compute with
        # the same code whatever version their nodes have installed.
        package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        try:
            ray.init(
                address=address,
                runtime_env={"py_modules": [package]},
                log_to_driver=False,
                logging_level=logging.WARNING,  # stderr keeps segwalk's own messages
            )
        except (ConnectionError, RuntimeError, ValueError) as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise UserError(f"--ray {self.address}: cannot connect to a Ray cluster ({first})") from None
        finally:
            for s, handler in saved.items():
                if handler is not None:
                    signal.signal(s, handler)

    def new_actor(self):
        return self.actor_class.remote(self.runtime_kw)

    def runtime_info(self, driver_info: dict) -> dict:
        """``configure_runtime``'s description, of the workers (what the results depend on)."""
        first = self.workers[0]
        keys = ("platform", "device_kind", "xla_flags")
        mixed = sorted({k for w in self.workers for k in keys if w.get(k) != first.get(k)})
        if mixed:
            self.log(
                f"warning: the Ray workers differ in {', '.join(mixed)}; trials may differ in the last bits "
                "depending on the worker that ran them (each worker is listed in the manifest's session)"
            )
        here = package_versions()
        for w in self.workers:
            differ = [
                f"{k} {w['versions'].get(k)} (driver {here.get(k)})"
                for k in LIBRARIES
                if w["versions"].get(k) != here.get(k)
            ]
            if differ:
                self.log(
                    f"warning: Ray worker {w['host']}:{w['pid']} has other library versions: {', '.join(differ)}; "
                    "its trials may differ from a local run's (the manifest records the driver's versions)"
                )
        info = dict(driver_info)
        info.update({k: first.get(k) for k in keys})
        info.update(device_count=len(self.workers), devices_used=1)
        info["ray"] = {
            "address": self.address,
            "resource": self.resource,
            "workers": [
                {k: w.get(k) for k in ("host", "node", "pid", "platform", "device_kind", "cache_dir", "versions")}
                for w in self.workers
            ],
            "driver_platform": driver_info.get("platform"),
        }
        return info

    def close(self):
        for a in self.actors:
            self.ray.kill(a)
        self.actors = []
        self.ray.shutdown()


def _check_reachable(address: str, timeout_s: float = 10.0):
    """Fail fast on a HOST:PORT nothing listens on (``ray.init`` keeps retrying for minutes)."""
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        if address in ("local",):  # Ray's own keyword: start a new local cluster
            return
        raise UserError(f"--ray {address}: not an address; give HOST:PORT (the head's port) or auto")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise UserError(
            f"--ray {address}: no Ray head answers there ({exc.strerror or exc}); start one (docs/CLUSTER.md) "
            "or check the address"
        ) from None


def connect(runtime: Runtime, max_workers: int, log) -> Cluster:
    """Connect to the cluster of ``runtime.ray`` and start its workers (kept for :class:`RayRun`)."""
    global _CLUSTER
    _CLUSTER = Cluster(runtime.ray, runtime, max_workers, log)
    return _CLUSTER


def driver_runtime(runtime: Runtime) -> Runtime:
    """The driver's own JAX: CPU only (it summarises some chunks), so it takes no GPU memory
    from a worker on the same node."""
    return dataclasses.replace(runtime, device="cpu", devices=None)


@dataclasses.dataclass
class _Call:
    kind: str  # "chunk" | "calibrate"
    what: object  # the Chunk, or the case ids to calibrate
    actor: object
    t0: float
    tries: int = 0


class RayRun(_Run):
    """``_Run`` with each group's chunks simulated by the cluster's workers."""

    def run(self):
        self.cluster = _CLUSTER
        if self.cluster is None:  # pragma: no cover - the engine connects first
            raise RuntimeError("internal: RayRun without a Ray cluster")
        ray = self.cluster.ray
        sweep = self.sweep
        self.job = ray.put(
            {
                "sweep": sweep.resolved,
                "sweep_hash": sweep.hash,
                "nan_trial_ids": self.nan_ids.tolist(),
                "batch_block": self.batch_block,
            }
        )
        try:
            super().run()
        finally:
            self.cluster.close()

    def _phaser_arrays(self, case_id: int) -> dict:
        phaser = self.phasers[case_id]
        return phaser_failure_arrays("") if phaser is None else phaser.to_dict()

    def run_group(self, group, pending):
        ray = self.cluster.ray
        sweep = self.sweep
        m = sweep.calibration_count
        pending_ids = set(int(t) for c in pending for t in c.trial_ids)
        case_ids = sorted(set(int(c) for ch in pending for c in sweep.case_of(ch.trial_ids)))
        need = [c for c in case_ids if not self.load_phaser(c)]
        orphan = [c for c in need if not set(sweep.calibration_ids(sweep.cases[c]).tolist()) <= pending_ids]
        holders = {
            c: [ch.chunk_id for ch in pending if np.isin(sweep.calibration_ids(sweep.cases[c]), ch.trial_ids).any()]
            for c in need
            if c not in orphan
        }
        raw = {cid for chunk_ids in holders.values() if len(chunk_ids) > 1 for cid in chunk_ids}
        fit_in: dict[int, list[int]] = {}  # chunk id -> cases whose whole block it holds (its worker fits them)
        for c, chunk_ids in holders.items():
            if len(chunk_ids) == 1 and chunk_ids[0] not in raw:
                fit_in.setdefault(chunk_ids[0], []).append(c)
        worker_fitted = {c for cs in fit_in.values() for c in cs}
        acc: dict[int, dict[int, dict]] = {c: {} for c in holders if c not in worker_fitted}  # fitted here
        cases_of = {ch.chunk_id: [int(c) for c in np.unique(sweep.case_of(ch.trial_ids))] for ch in pending}

        def ready(ch) -> bool:
            own = fit_in.get(ch.chunk_id, ())
            return ch.chunk_id in raw or all(c in self.phasers or c in own for c in cases_of[ch.chunk_id])

        def submit(call: _Call):
            if call.kind == "calibrate":
                ref = call.actor.calibrate.remote(self.job, group, call.what)
            else:
                cid = call.what.chunk_id
                own = fit_in.get(cid, [])
                phasers = {c: self._phaser_arrays(c) for c in cases_of[cid] if c not in own and cid not in raw}
                ref = call.actor.run_chunk.remote(self.job, cid, phasers, own, cid in raw)
            calls[ref] = call

        calls: dict = {}
        free = list(self.cluster.actors)
        waiting = list(pending)
        buffer: list = []  # raw chunks simulated, waiting for a Phaser fitted here
        if orphan:
            submit(_Call("calibrate", orphan, free.pop(0), time.time()))
        while waiting or calls:
            for ch in [ch for ch in waiting if ready(ch)]:
                if not free:
                    break
                waiting.remove(ch)
                submit(_Call("chunk", ch, free.pop(0), time.time()))
            if not calls:  # pragma: no cover - every block's chunks are always ready
                raise RuntimeError(f"internal: chunks {[c.chunk_id for c in waiting]} wait for Phasers never fitted")
            (ref,), _ = ray.wait(list(calls), num_returns=1)
            call = calls.pop(ref)
            try:
                result = ray.get(ref)
            except ray.exceptions.RayTaskError as exc:  # our code raised on the worker
                if isinstance(getattr(exc, "cause", None), ChunkError):  # a metric failed: as a local run
                    raise exc.cause from None
                what = f"chunk {call.what.chunk_id}" if call.kind == "chunk" else f"calibration of cases {call.what}"
                raise RuntimeError(f"{what} failed on a Ray worker: {str(exc).strip().splitlines()[-1]}") from None
            except ray.exceptions.RayError as exc:  # the worker died and Ray gave up on it
                if call.tries >= RESUBMITS:
                    raise RuntimeError(
                        f"Ray workers kept failing ({type(exc).__name__}); `segwalk resume {self.store.path} --ray` "
                        "continues from the chunks done"
                    ) from None
                self.cluster.actors.remove(call.actor)
                replacement = self.cluster.new_actor()
                self.cluster.actors.append(replacement)
                self.log(f"warning: a Ray worker failed ({type(exc).__name__}); resubmitting on a new worker")
                submit(dataclasses.replace(call, actor=replacement, tries=call.tries + 1))
                continue
            free.append(call.actor)
            if call.kind == "calibrate":
                for c, arrays in result.items():
                    self.save_phaser(int(c), arrays)
                continue
            chunk = call.what
            if "obs" not in result:
                for c, arrays in result["phasers"].items():
                    self.save_phaser(int(c), arrays)  # before the rows that use it
                for key, msg in result["notes"]:
                    if key != "phaser":  # the driver reports Phaser failures itself
                        self.warn_once(key, msg)
                self.record_chunk(chunk, result["frame"], result["series"], call.t0)
                continue
            obs = result["obs"]
            for i, tid in enumerate(chunk.trial_ids):
                c = int(tid) // sweep.trials
                if c in acc and int(tid) - sweep.cases[c].first_trial < m:
                    acc[c][int(tid)] = self.trial_obs(obs, i)
            for c in [c for c, got in acc.items() if len(got) == m]:
                got = acc.pop(c)
                self.fit_phaser(c, [got[t] for t in sorted(got)])
            buffer.append((chunk, obs, call.t0))
            still = []
            for ch, ob, start in buffer:
                if all(c in self.phasers for c in cases_of[ch.chunk_id]):
                    self.finish_chunk(ch, ob, start)
                else:
                    still.append((ch, ob, start))
            buffer = still
        if buffer or acc:  # pragma: no cover - the chunk layout guarantees this never happens
            raise RuntimeError(f"internal: chunks {[c.chunk_id for c, _, _ in buffer]} lack a Phaser")

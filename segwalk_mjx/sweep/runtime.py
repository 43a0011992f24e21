"""The runtime of a sweep process and its provenance.

Owns the JAX platform, XLA flags and compilation cache (:class:`Runtime`, :func:`configure_runtime`,
applied before any JAX computation; ``runtime_record`` / ``recorded_runtime``: how ``resume`` keeps
them), the process-wide simulators (``get_simulator``, ``group_simulator``, ``time_blocks``,
``batch_blocks``), what the manifest records a trial's numbers depend on (``results_depend_on``),
and the versions and git state of a run (``package_versions``, ``git_info``). JAX and MuJoCo are
imported inside the functions that need them: the CLI imports this module at start-up.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import os
import platform
import subprocess
import sys
from pathlib import Path

from segwalk_mjx.sweep.config import Sweep, UserError

DEFAULT_CACHE_DIR = "~/.cache/segwalk_mjx/jax"
CPU_DETERMINISM_FLAG = "--xla_cpu_max_isa=AVX"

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
    # XLA reads its flags when JAX starts: if it already had, xla_flags may not be what ran.
    info["jax_started_before_runtime"] = initialized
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


def time_blocks(sweep: Sweep) -> dict[str, int]:
    """``time_block`` of every segment count of ``sweep`` (manifest keys are strings), for the
    session record: on GPU a trial's last bits may depend on it, as on the batch size."""
    return {str(n): sweep.time_block(n) for n in sweep.groups()}


def group_simulator(sweep: Sweep, group: tuple[int, float], batch_block: int | None):
    """The Simulator that runs the chunks of ``group`` (segment count, duration s): shared by
    every duration of that segment count when they have a common time block."""
    n_segments, duration = group
    block = sweep.time_block(n_segments)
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
        "jax_started_before_runtime": info.get("jax_started_before_runtime"),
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
    """The commit (and whether the tracked tree differs from it) that records name. A copied
    working tree whose ``.git`` is another commit's (the GPU host gets the landed main's beside
    this session's files) names the real one in ``SEGWALK_SOURCE_COMMIT``; git's own answer is
    then kept as ``checkout_commit``."""
    root = Path(__file__).resolve().parents[2]
    source = os.environ.get("SEGWALK_SOURCE_COMMIT")
    if source:
        checkout = _git_checkout(root)["commit"]
        return {"commit": source, "dirty": None, "checkout_commit": checkout, "source": "SEGWALK_SOURCE_COMMIT"}
    return _git_checkout(root)


def _git_checkout(root: Path) -> dict:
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


def _stderr(msg: str):
    try:
        from tqdm import tqdm

        tqdm.write(msg, file=sys.stderr)
    except ImportError:  # pragma: no cover
        print(msg, file=sys.stderr)


def commits_text(manifest: dict) -> str:
    """The code a run's chunks came from: 'abc123def456', 'abc123def456 (dirty)', or, for a
    run resumed at other code, every distinct commit in session order ('a, then b')."""
    seen = []
    for git in [manifest.get("git") or {}] + [s.get("git") or {} for s in manifest.get("sessions") or [] if "git" in s]:
        text = f"{str(git.get('commit') or '?')[:12]}{' (dirty)' if git.get('dirty') else ''}"
        if text not in seen:
            seen.append(text)
    return ", then ".join(seen)


def devices_text(manifest: dict, ledger: list[dict]) -> str:
    """The card(s) a run's chunks ran on: the manifest's device, or, for a run resumed on other
    cards, each card with its chunks from the ledger ('H100 (chunks 0-2), H200 (chunks 3-9)')."""
    first = manifest.get("device") or {}
    sessions = manifest.get("sessions") or []
    by_kind: dict[str, list[int]] = {}
    for entry in ledger:
        i = entry.get("session")
        session = sessions[i] if isinstance(i, int) and 0 <= i < len(sessions) else {}
        by_kind.setdefault(str(session.get("device_kind") or first.get("device_kind") or "?"), []).append(
            int(entry["chunk"])
        )
    if len(by_kind) <= 1:
        return str(first.get("device_kind", "?"))
    return ", ".join(f"{kind} (chunks {_ranges(chunks)})" for kind, chunks in by_kind.items())


def _ranges(ids: list[int]) -> str:
    """[0, 1, 2, 5, 7, 8] -> '0-2, 5, 7-8'."""
    ids, runs = sorted(set(ids)), []
    for i in ids:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)


def code_change_warning(first: dict | None, now: dict) -> str | None:
    """A resume's warning when its code is not the code the run started with (None if it is)."""
    first = first or {}
    if first.get("commit") == now.get("commit") and not (first.get("dirty") or now.get("dirty")):
        return None

    def name(git):
        return f"{str(git.get('commit') or 'unknown')[:12]}{' with uncommitted changes' if git.get('dirty') else ''}"

    return (
        f"warning: this session runs code at {name(now)}, the run started at {name(first)}; chunks simulated now "
        "come from that code (each session's commit is in the manifest's sessions and the report)"
    )

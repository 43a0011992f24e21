"""``sweep.chunk_size = "auto"`` (the default): the trials per chunk, picked when the run starts.

A chunk is one batched rollout, so its size trades throughput (a GPU wants large batches) against
memory (the batch must fit) and against what a kill loses (one chunk). The plan takes the
largest size that

1. fits ``MEMORY_FRACTION`` of the free memory of the device the run uses (GPU: its allocator's
   free bytes, for ``CHUNKS_ON_DEVICE`` chunks at once, one with ``SEGWALK_OVERLAP=0``; CPU: the
   host's available RAM), at :func:`bytes_per_trial` per trial;
2. is at most ``MAX_CHUNK`` of the platform;
3. is at most the trials of the largest (segments, trial length) group (a chunk holds one
   group's trials, so a larger one would be padding);

then, among the sizes from that one down to a quarter of it, the largest whose chunks need no
padding, else the one that pads least (the largest on ties). Why a quarter: ``paper.toml``'s
groups of 3,000 and 1,000 trials then get 1,000 (none padded) instead of 1,500 (a quarter of the
work padded); how much rate a GPU loses at a smaller batch is the card's (``segwalk bench
--batches``), and is not modelled here. ``segwalk validate`` shows the plan for the benchmarked GPU; ``segwalk run``
records the size it used as an override, as ``--chunk-size N`` would, so ``segwalk resume``
lays out the same chunks (and the manifest's ``chunk_plan`` says why that size).
"""

from __future__ import annotations

import dataclasses
import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from segwalk_mjx.sweep.config import Sweep

# Per-trial peak device memory of the engine's rollout, measured by `segwalk bench` on one H100
# (row a, rough terrain, 1 s), body contact and the derived dimensions: 1,766 kB at 3 segments
# (batches 1,000 and 8,192) and 1,957 kB at 8 (batch 4,096), docs/bench/h100_{3,8}seg_rough_76594ba.json;
# a line through both, less their 25-sample observation record.
STATE_BYTES_BASE = 1_651_000.0  # B per trial
STATE_BYTES_PER_SEGMENT = 36_600.0  # B per trial and segment
# Observation record in memory: 65 B per segment and sample (float32 positions, axes, feet,
# angles; bool contacts; int8 codes), 13 B per sample (ground height, flags).
OBS_SEGMENT_SAMPLE_BYTES, OBS_SAMPLE_BYTES = 65, 13
# The record is held twice on the host (the chunk being summarised while the next one returns).
HOST_RECORD_COPIES = 2

# Chunks on a GPU at once: the runner queues the next chunk behind the one simulating (overlap).
CHUNKS_ON_DEVICE = 2
MEMORY_FRACTION = 0.6  # of the free memory; XLA needs working room beyond the measured peak
MAX_CHUNK = {
    # H100, 3 segments: 16,384 trials ran 11% faster than 8,192 (issue 12's table), for chunks
    # twice as long to lose on a kill; larger batches were not measured.
    "gpu": 8192,
    # CPU runs a chunk in fixed sub-batches (sim.rollout.CPU_BATCH_BLOCK), so its size only sets
    # the files and what a kill loses; 256 was the fixed default before this plan.
    "cpu": 256,
}
NOMINAL_FREE_BYTES = {"gpu": 80e9}  # the benchmarked H100, for validate and for a Ray cluster's workers


@dataclasses.dataclass(frozen=True)
class ChunkPlan:
    chunk_size: int
    platform: str  # "cpu" | "gpu"
    free_bytes: float | None  # what the plan assumed was free (None: not known, no memory limit)
    measured: bool  # free_bytes was read from the device, not nominal
    bytes_per_trial: float  # the largest group's, device side (GPU: times the chunks it holds at once)
    limited_by: str  # "memory" | "max_chunk" | "trials": what set the upper bound
    bound: int  # the upper bound; chunk_size is the size at most this that pads least
    padding: float  # share of simulated trial-steps that are padding at chunk_size

    def record(self) -> dict:
        return dataclasses.asdict(self)

    def describe_nominal(self) -> str:
        return f"planned for a {self.free_bytes / 1e9:.0f} GB GPU; a run plans it for its device"

    def describe(self) -> str:
        mem = "unknown memory" if self.free_bytes is None else f"{self.free_bytes / 1e9:.3g} GB of free memory"
        mem += "" if self.measured or self.free_bytes is None else " (nominal)"
        why = {
            "memory": f"{MEMORY_FRACTION:.0%} of {mem} at ~{self.bytes_per_trial / 1e6:.2g} MB per trial",
            "max_chunk": f"the {self.platform} maximum {MAX_CHUNK[self.platform]} ({mem})",
            "trials": f"the trials of the largest group ({mem})",
        }[self.limited_by]
        return (
            f"chunk_size auto: {self.chunk_size} trials per chunk on {self.platform} ({self.padding:.0%} padding), "
            f"at most {self.bound}: {why}"
        )


def record_bytes(n_segments: int, n_samples: float) -> float:
    """Bytes of one trial's observation record in memory."""
    return n_samples * (OBS_SEGMENT_SAMPLE_BYTES * n_segments + OBS_SAMPLE_BYTES)


def bytes_per_trial(n_segments: int, n_samples: int) -> tuple[float, float]:
    """(device, host) bytes one trial of ``n_segments`` with ``n_samples`` observations needs."""
    record = record_bytes(n_segments, n_samples)
    return STATE_BYTES_BASE + STATE_BYTES_PER_SEGMENT * n_segments + record, HOST_RECORD_COPIES * record


def free_memory(platform: str) -> tuple[float | None, bool]:
    """(free bytes of the first device of ``platform``, whether measured) in this process."""
    if platform == "cpu":
        try:
            return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")), True
        except (ValueError, OSError, AttributeError):
            return None, False
    try:
        import jax

        stats = jax.local_devices()[0].memory_stats() or {}
        if "bytes_limit" in stats:
            return float(stats["bytes_limit"] - stats.get("bytes_in_use", 0)), True
    except Exception:  # a backend without memory statistics: fall back to the nominal card
        pass
    return NOMINAL_FREE_BYTES.get(platform), False


def overlap_enabled(platform: str | None) -> bool:
    """Whether chunk k+1 simulates while chunk k is summarised and written: on a GPU, unless
    ``SEGWALK_OVERLAP=0``; on CPU only with ``SEGWALK_OVERLAP=1``."""
    if os.environ.get("SEGWALK_OVERLAP") in ("0", "1"):
        return os.environ["SEGWALK_OVERLAP"] == "1"
    return (platform or "cpu").lower() != "cpu"


def plan_chunk_size(
    sweep, platform: str, free_bytes: float | None = None, measured: bool = False, chunks_on_device: int | None = None
) -> ChunkPlan:
    """The chunk size of ``sweep`` on ``platform`` with ``free_bytes`` free (module docstring).
    On CPU the device is the host, so its memory bounds device and host parts together.
    ``chunks_on_device``: chunks a GPU holds at once (None: CHUNKS_ON_DEVICE with overlap, else 1)."""
    from segwalk_mjx.sweep.cost import least_padding_chunk_size

    platform = "cpu" if platform == "cpu" else "gpu"
    if chunks_on_device is None:
        chunks_on_device = CHUNKS_ON_DEVICE if overlap_enabled(platform) else 1
    need = 0.0
    for n, duration in sweep.group_keys():
        samples = sweep.sim_config(n, duration).n_samples
        device, host = bytes_per_trial(n, samples)
        need = max(need, device + host if platform == "cpu" else chunks_on_device * device)
    bounds = {"max_chunk": MAX_CHUNK[platform], "trials": largest_group_trials(sweep)}
    if free_bytes is not None:
        bounds["memory"] = max(1, int(MEMORY_FRACTION * free_bytes // need))
    limited_by = min(bounds, key=lambda k: (bounds[k], k != "memory"))
    top = bounds[limited_by]
    size, padding = least_padding_chunk_size(sweep, top, top // 4)
    return ChunkPlan(size, platform, free_bytes, measured, need, limited_by, top, padding)


def largest_group_trials(sweep) -> int:
    """Trials of the largest (segments, trial length) group: a chunk larger than this is padding."""
    sizes = [
        sum(c.trials for c in sweep.cases if c.n_segments == n and c.duration_s == duration)
        for n, duration in sweep.group_keys()
    ]
    return max([1, *sizes])


def sized_for_fewer_trials(sweep: Sweep, overrides: dict) -> tuple[Sweep, dict, str | None]:
    """``--trials`` without ``--chunk-size``, below the file's ``chunk_size``: the size is planned
    as ``auto`` plans it (the file's size was chosen for its own trial count and would be mostly
    padding). Returns (sweep, overrides, a note for the user or None when nothing changed)."""
    if "trials" not in overrides or "chunk_size" in overrides or sweep.chunk_size_auto:
        return sweep, overrides, None
    largest = largest_group_trials(sweep)
    if sweep.chunk_size <= largest:
        return sweep, overrides, None
    auto = with_chunk_size(sweep, "auto")
    note = (
        f"--trials {overrides['trials']}: the file's chunk_size {sweep.chunk_size} is larger than the "
        f"{largest} trials of its largest group, so the chunk size is planned as 'auto' "
        "(--chunk-size N fixes it)"
    )
    return auto, {**overrides, "chunk_size": "auto"}, note


def nominal_plan(sweep) -> ChunkPlan:
    """The plan ``validate`` shows: the benchmarked GPU with its whole memory free."""
    return plan_chunk_size(sweep, "gpu", NOMINAL_FREE_BYTES["gpu"], measured=False, chunks_on_device=CHUNKS_ON_DEVICE)


def plan_auto_chunks(sweep: Sweep, info: dict, overrides: dict | None, log) -> tuple[Sweep, dict]:
    """``sweep`` at the chunk size planned for the session's device when its size is "auto"
    (:mod:`segwalk_mjx.sweep.chunk_plan`), and ``overrides`` with that size, so that resume
    lays out the same chunks; unchanged otherwise."""
    overrides = dict(overrides or {})
    if not sweep.chunk_size_auto:
        return sweep, overrides
    platform = info.get("platform") or "cpu"
    if info.get("ray"):  # the workers' memory is not visible from here
        free, measured = NOMINAL_FREE_BYTES.get(platform), False
    else:
        free, measured = free_memory(platform)
    plan = plan_chunk_size(sweep, platform, free, measured)
    planned = with_chunk_size(sweep, plan.chunk_size)
    planned.chunk_plan = plan
    log(plan.describe())
    return planned, {**overrides, "chunk_size": plan.chunk_size}


def with_chunk_size(sweep: Sweep, chunk_size: int | str) -> Sweep:
    """``sweep`` with ``sweep.chunk_size`` set to ``chunk_size`` (an integer or "auto")."""
    from segwalk_mjx.sweep.config import sweep_from_dict

    size = chunk_size if chunk_size == "auto" else int(chunk_size)
    return sweep_from_dict(sweep.resolved, chunk_size=size, source=f"sweep {sweep.name!r}")


def with_stored_chunk_size(sweep: Sweep, manifest: dict) -> Sweep:
    """An "auto" ``sweep`` at the chunk size of the run in ``manifest`` (as it was when it ran)."""
    stored = ((manifest.get("sweep") or {}).get("sweep") or {}).get("chunk_size")
    ok = isinstance(stored, int) and not isinstance(stored, bool) and stored >= 1
    return with_chunk_size(sweep, stored) if ok else sweep

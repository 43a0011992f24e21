"""What a sweep will cost, before it runs: env-steps, chunks, files, disk, time, memory per chunk.

Everything is computed from counts (O(number of segment counts), whatever the number of trials).

Time comes from the recorded benchmarks, ``docs/bench/*.json`` (written by ``segwalk bench``;
``$SEGWALK_BENCH_DIR`` points elsewhere): the engine row (a) of the device kind asked for, at the
robot length nearest the sweep's (log-log interpolation between two lengths, flagged when
extrapolated), at the chunk size, among the rows benchmarked at the robot's own speed-relevant
physics (``SPEED_FIELDS``; when none was, the shipped rows, and the estimate says so): the time of
one batched step is interpolated linearly between benchmarked batches and extended below the
smallest along the line through the two smallest (``_step_time``); a length benchmarked at one
batch only borrows the batch dependence of the nearest length benchmarked at more, and with no
such length a smaller chunk is assumed to take as long per step as the benchmarked batch (an upper
bound on time). Compile time is added once per compiled simulator (per segment count when its
trial lengths share a time block, else per segment count and length).

Disk sizes are per-file constants measured on a results directory of this version (3-segment
robot): a chunk table is ~26 kB of schema plus ~315 B per trial; a kept time series is
~8.5 kB plus 65 B per segment and 13 B per observation sample; a Phaser ~5.3 kB.
"""

from __future__ import annotations

import bisect
import dataclasses
import glob
import json
import math
import os
from pathlib import Path

from segwalk_mjx.model.builder import PhysicsConfig
from segwalk_mjx.sweep.chunk_plan import bytes_per_trial, record_bytes

TABLE_FILE_BYTES, TABLE_ROW_BYTES = 26_000, 315
SERIES_FILE_BYTES, SERIES_SEGMENT_SAMPLE_BYTES, SERIES_SAMPLE_BYTES = 8_500, 65, 13
PHASER_BYTES = 5_300
LEDGER_LINE_BYTES, LEDGER_FILE_BYTES = 200, 110

# Warn above these (a sweep that size is more likely a typo than a plan).
WARN_SECONDS = 7 * 86400
WARN_FILES = 100_000
WARN_DISK_BYTES = 100e9
WARN_PADDING = 0.5
PADDING_HINT = 0.05  # above this, validate names the chunk size that pads least
WARN_MEMORY_FRACTION = 0.8


# Physics fields that set the speed of a step (the solver's work and the contacts it sees); a
# benchmark record's settings name them (absent: the shipped value, as the bench then ran).
SPEED_FIELDS = ("iterations", "ls_iterations", "solver", "cone", "jacobian", "contact_cap", "flex_armature")
_SHIPPED = PhysicsConfig()


def speed_physics(values: dict) -> tuple:
    """The ``SPEED_FIELDS`` of ``values`` (a physics table or a bench record's settings), the
    shipped value where one is absent or None."""
    return tuple(getattr(_SHIPPED, f) if values.get(f) is None else values[f] for f in SPEED_FIELDS)


def physics_text(key: tuple) -> str:
    """The fields of a ``speed_physics`` key that differ from the shipped ones ("shipped": none)."""
    diff = [f"{f} {v}" for f, v, s in zip(SPEED_FIELDS, key, SHIPPED_SPEED, strict=True) if v != s]
    return ", ".join(diff) or "the shipped"


SHIPPED_SPEED = speed_physics({})  # the shipped physics' SPEED_FIELDS


def bench_dir() -> Path:
    return Path(os.environ.get("SEGWALK_BENCH_DIR") or Path(__file__).resolve().parents[2] / "docs" / "bench")


@dataclasses.dataclass(frozen=True)
class EngineRate:
    platform: str  # "cpu" | "gpu"
    device: str
    host_cpus: int | None
    n_segments: int
    batch: int
    steps_per_s: float
    compile_s: float | None
    bytes_per_env: float | None
    seconds: float  # simulated per trial in the benchmark
    source: str
    physics: tuple = SHIPPED_SPEED  # the row's SPEED_FIELDS


def load_rates(folder: Path | None = None) -> list[EngineRate]:
    """Engine rows of every benchmark record in ``folder`` (unreadable records are skipped)."""
    out = []
    for path in sorted(glob.glob(str(Path(folder or bench_dir()) / "*.json"))):
        try:
            rec = json.loads(Path(path).read_text())
            platform = "cpu" if str(rec.get("platform", "")).lower() == "cpu" else "gpu"
            for row in rec.get("rows", []):
                if row.get("row") != "a_engine" or not row.get("steps_per_s"):
                    continue
                out.append(
                    EngineRate(
                        platform=platform,
                        device=str(rec.get("device", platform)),
                        host_cpus=rec.get("host_cpus"),
                        n_segments=int(row["n_segments"]),
                        batch=int(row["batch"]),
                        steps_per_s=float(row["steps_per_s"]),
                        compile_s=row.get("compile_s"),
                        bytes_per_env=row.get("peak_bytes_per_env"),
                        seconds=float((rec.get("settings") or {}).get("seconds", 1.0)),
                        source=f"docs/bench/{Path(path).name}",
                        physics=speed_physics(rec.get("settings") or {}),
                    )
                )
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return out


@dataclasses.dataclass
class Group:
    n_segments: int
    chunks: int
    trials: int
    steps_per_trial: int
    samples_per_trial: int
    duration_s: float = 20.0  # s per trial in this group


@dataclasses.dataclass
class Cost:
    groups: list[Group]
    chunk_size: int
    env_steps: int  # simulated, padding included
    env_steps_real: int
    chunks: int
    files: int
    disk_bytes: float

    @property
    def padding(self) -> float:
        return 1.0 - self.env_steps_real / self.env_steps if self.env_steps else 0.0


def estimate(sweep) -> Cost:
    groups = []
    for (n, duration), chunks in sweep.group_chunk_counts().items():
        cfg = sweep.sim_config(n, duration)
        trials = sum(c.trials for c in sweep.cases if c.n_segments == n and c.duration_s == duration)
        groups.append(Group(n, chunks, trials, cfg.n_steps, cfg.n_samples, duration))
    cs = sweep.chunk_size
    env_steps = sweep.env_steps()
    real = sum(g.trials * g.steps_per_trial for g in groups)
    n_chunks = sum(g.chunks for g in groups)
    n_cases = len(sweep.cases)
    keep = min(sweep.output["timeseries_trials"], sweep.trials)
    every = sweep.output["timeseries_every"]
    series = 0.0
    for g in groups:
        cases = sum(c.n_segments == g.n_segments and c.duration_s == g.duration_s for c in sweep.cases)
        samples = math.ceil(g.samples_per_trial / every)
        per = SERIES_FILE_BYTES + samples * (SERIES_SEGMENT_SAMPLE_BYTES * g.n_segments + SERIES_SAMPLE_BYTES)
        series += cases * keep * per
    tables = n_chunks * TABLE_FILE_BYTES + 2 * sweep.n_trials * TABLE_ROW_BYTES + TABLE_FILE_BYTES  # + trials.parquet
    ledger = n_chunks * LEDGER_LINE_BYTES + (n_chunks + n_cases * keep) * LEDGER_FILE_BYTES
    disk = tables + series + n_cases * PHASER_BYTES + ledger
    files = n_chunks + n_cases * keep + n_cases + 1
    return Cost(groups, cs, env_steps, real, n_chunks, files, disk)


def padding_at(sweep, chunk_size: int) -> float:
    """Share of the simulated trial-steps that would be padding at ``chunk_size`` (same layout rules)."""
    from segwalk_mjx.sweep.config import _group_chunk_count

    real = padded = 0
    for n, duration in sweep.group_keys():
        cases = [c for c in sweep.cases if c.n_segments == n and c.duration_s == duration]
        steps = sweep.sim_config(n, duration).n_steps
        real += sum(c.trials for c in cases) * steps
        padded += _group_chunk_count(cases, sweep.calibration_count, chunk_size) * chunk_size * steps
    return 1.0 - real / padded if padded else 0.0


def least_padding_chunk_size(sweep, top: int | None = None, lowest: int | None = None) -> tuple[int, float]:
    """(chunk size, its padding) with the least padding among sizes from ``top`` (the sweep's)
    down to ``lowest`` (half of ``top``), the largest such size on ties (fewer chunks): a
    smaller batch that wastes nothing."""
    top = sweep.chunk_size if top is None else top
    lowest = max(1, top // 2) if lowest is None else max(1, lowest)
    best = (top, padding_at(sweep, top))
    for size in range(top - 1, lowest - 1, -1):
        if best[1] == 0.0:
            break
        pad = padding_at(sweep, size)
        if pad < best[1] - 1e-12:
            best = (size, pad)
    return best


@dataclasses.dataclass
class TimeEstimate:
    platform: str
    device: str
    seconds: float
    compile_s: float
    detail: str
    bytes_per_chunk: float | None


def _step_time_curve(rows: list[EngineRate]) -> list[tuple[int, float]]:
    """(batch, seconds per batched physics step) of ``rows``, one point per batch (duplicates of a
    batch averaged), sorted by batch."""
    by_batch: dict[int, list[float]] = {}
    for r in rows:
        by_batch.setdefault(r.batch, []).append(r.batch / r.steps_per_s)
    return sorted((b, sum(t) / len(t)) for b, t in by_batch.items())


def _on_line(p1: tuple[int, float], p2: tuple[int, float], batch: int) -> float:
    """Step time at ``batch`` on the line through the curve points ``p1`` and ``p2``."""
    (b1, t1), (b2, t2) = p1, p2
    return t1 + (batch - b1) * (t2 - t1) / (b2 - b1)


def _step_time(curve: list[tuple[int, float]], batch: int) -> tuple[float, str]:
    """(seconds per batched step at ``batch``, how it was derived) from a curve of at least one point.

    A GPU's step time is nearly affine in the batch (a latency floor plus a cost per trial), so
    between two benchmarked batches it is interpolated linearly, and below the smallest it follows
    the line through the two smallest, never below perfect scaling. Above the largest the rate is
    held. With one point a smaller batch is assumed to take as long (an upper bound on time)."""
    (b_min, t_min), (b_max, t_max) = curve[0], curve[-1]
    if batch >= b_max:
        return t_max * batch / b_max, ""
    if len(curve) == 1:
        return t_min, f"scaled down from batch {b_min}: an upper bound on time"
    if batch < b_min:
        return max(_on_line(curve[0], curve[1], batch), t_min * batch / b_min), f"extrapolated below batch {b_min}"
    i = bisect.bisect_left([b for b, _ in curve], batch)  # curve[i - 1] < batch <= curve[i]
    if curve[i][0] == batch:
        return curve[i][1], ""
    return _on_line(curve[i - 1], curve[i], batch), f"interpolated between batches {curve[i - 1][0]} and {curve[i][0]}"


def _rate_for(rates: list[EngineRate], n: int, batch: int) -> tuple[float, EngineRate, str]:
    """(env-steps/s, the row it came from, how it was derived) for ``n`` segments at ``batch``."""
    curves = {m: _step_time_curve([r for r in rates if r.n_segments == m]) for m in {r.n_segments for r in rates}}
    shaped = sorted(m for m, c in curves.items() if len(c) > 1)

    def at_batch(m: int) -> tuple[float, str]:
        curve = curves[m]
        if len(curve) == 1 and shaped:
            # One batch for this length: take the batch dependence of the nearest length with more.
            other = min(shaped, key=lambda k: (abs(k - m), k))
            b0, t0 = curve[0]
            if batch < b0:
                ratio = _step_time(curves[other], batch)[0] / _step_time(curves[other], b0)[0]
                return batch / (t0 * ratio), f"batch curve of the {other}-segment rows below batch {b0}"
        t, how = _step_time(curve, batch)
        return batch / t, how

    def row_of(m: int) -> EngineRate:
        # The row reported as the source: the largest batch not above the chunk size, else the smallest.
        mine = [r for r in rates if r.n_segments == m]
        return max(mine, key=lambda r: (r.batch <= batch, r.batch if r.batch <= batch else -r.batch))

    notes = []
    ns = sorted(curves)
    if n in curves:
        rate, how = at_batch(n)
        row = row_of(n)
    elif len(ns) == 1:
        rate, how = at_batch(ns[0])
        rate *= ns[0] / n  # cost per step taken proportional to length
        row = row_of(ns[0])
        notes.append(f"scaled from {ns[0]} segments")
    else:
        lo = max([m for m in ns if m < n], default=ns[0])
        hi = min([m for m in ns if m > n], default=ns[-1])
        if lo == hi:
            lo, hi = (ns[0], ns[1]) if n < ns[0] else (ns[-2], ns[-1])
        (rate_lo, how_lo), (rate_hi, how_hi) = at_batch(lo), at_batch(hi)
        slope = math.log(rate_hi / rate_lo) / math.log(hi / lo)
        nearer = lo if abs(n - lo) <= abs(n - hi) else hi
        row, how = row_of(nearer), how_lo if nearer == lo else how_hi
        rate = rate_lo * (n / lo) ** slope
        notes.append(f"{'interpolated' if lo < n < hi else 'extrapolated'} from {lo} and {hi} segments")
    if how:
        notes.append(how)
    return rate, row, ", ".join(notes)


def time_estimates(sweep, cost: Cost, platform: str | None = None, rates=None) -> list[TimeEstimate]:
    """One estimate per device kind with a benchmark (or only ``platform``: "cpu" | "gpu")."""
    rates = load_rates() if rates is None else rates
    out = []
    for plat in ("cpu", "gpu") if platform is None else (platform,):
        mine = [r for r in rates if r.platform == plat]
        if not mine:
            continue
        total = compile_s = 0.0
        parts, sources = [], []
        bytes_per_chunk = None
        compiled = set()  # one compile per robot length with a time block, else per trial length
        for g in cost.groups:
            physics = speed_physics(dataclasses.asdict(sweep.physics_for(g.n_segments)))
            same = [r for r in mine if r.physics == physics]
            rows = same or [r for r in mine if r.physics == SHIPPED_SPEED] or mine
            rate, row, how = _rate_for(rows, g.n_segments, cost.chunk_size)
            if not same:
                ours = physics_text(physics)
                other = f"benchmarked with {physics_text(row.physics)} physics, not this sweep's {ours}"
                how = ", ".join(filter(None, [how, other]))
            total += g.chunks * cost.chunk_size * g.steps_per_trial / rate
            program = (g.n_segments,) if sweep.time_block(g.n_segments) else (g.n_segments, g.duration_s)
            if program not in compiled:
                compiled.add(program)
                compile_s += float(row.compile_s or 0.0)
            part = f"{g.n_segments} seg {rate:.3g} env-steps/s" + (f" ({how})" if how else "")
            if part not in parts:  # one per robot length, not per trial length
                parts.append(part)
            sources.append(row.source)
            per_env = [r.bytes_per_env for r in rates if r.bytes_per_env and r.n_segments == g.n_segments]
            if per_env:
                # The benchmark's per-env peak holds its own observation record; add the rest.
                extra = g.samples_per_trial * max(0.0, 1.0 - row.seconds / g.duration_s)
                b = cost.chunk_size * (per_env[0] + record_bytes(g.n_segments, extra))
            elif any(r.bytes_per_env for r in rates):
                # No measured peak at this length: the chunk planner's model of it.
                b = cost.chunk_size * bytes_per_trial(g.n_segments, g.samples_per_trial)[0]
            else:
                continue
            bytes_per_chunk = max(bytes_per_chunk or 0.0, b)
        device = mine[0].device + (f", {mine[0].host_cpus} cores" if plat == "cpu" and mine[0].host_cpus else "")
        detail = "; ".join(parts) + "; " + ", ".join(sorted(set(sources)))
        out.append(TimeEstimate(plat, device, total + compile_s, compile_s, detail, bytes_per_chunk))
    return out


def fmt_duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    if seconds < 365 * 86400:
        return f"{seconds / 86400:.0f} days"
    return f"{seconds / (365 * 86400):.1f} years"


def fmt_bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def _memory_of(platform: str) -> float | None:
    if platform == "gpu":
        return 80e9  # the benchmarked H100
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def report(sweep, platform: str | None = None, rates=None) -> tuple[list[str], list[str]]:
    """(lines for ``validate``, warnings) about what ``sweep`` will cost."""
    cost = estimate(sweep)
    lines = [
        f"  cost: {cost.env_steps:.3g} env-steps"
        + (f" ({cost.padding:.0%} of them padding)" if cost.padding >= 0.005 else "")
        + f" in {cost.chunks} chunks; {cost.files} files, ~{fmt_bytes(cost.disk_bytes)} on disk",
    ]
    warnings = []
    estimates = time_estimates(sweep, cost, platform, rates)
    if not estimates:
        lines.append(
            f"  time: no benchmark record for {platform or 'any device'} in {bench_dir()} (segwalk bench writes one)"
        )
    for e in estimates:
        lines.append(
            f"  time on {e.platform} ({e.device}): ~{fmt_duration(e.seconds)} incl. ~{fmt_duration(e.compile_s)}"
            f" compile ({e.detail})"
        )
        if e.bytes_per_chunk:
            limit = _memory_of(e.platform)
            if limit and e.bytes_per_chunk > WARN_MEMORY_FRACTION * limit:
                warnings.append(
                    f"a chunk of {cost.chunk_size} trials needs ~{fmt_bytes(e.bytes_per_chunk)} on {e.platform} "
                    f"(about {fmt_bytes(limit)} there); lower sweep.chunk_size"
                )
    chunk_bytes = [e.bytes_per_chunk for e in estimates if e.bytes_per_chunk]
    if chunk_bytes:
        lines.append(
            f"  memory: ~{fmt_bytes(max(chunk_bytes))} per chunk of {cost.chunk_size} (from the per-trial peak "
            "measured on the GPU; the chunk planner's model for a length without one)"
        )
    if estimates and all(e.seconds > WARN_SECONDS for e in estimates):
        fastest = min(estimates, key=lambda e: e.seconds)
        warnings.append(
            f"{sweep.n_trials} trials ({cost.env_steps:.3g} env-steps) take ~{fmt_duration(fastest.seconds)} even on "
            f"{fastest.platform}; check sweep.trials, the grid and sweep.duration_s"
        )
    if cost.files > WARN_FILES:
        warnings.append(f"the results directory will hold {cost.files} files; raise sweep.chunk_size or lower trials")
    if cost.disk_bytes > WARN_DISK_BYTES:
        warnings.append(
            f"the results need ~{fmt_bytes(cost.disk_bytes)} of disk; lower output.timeseries_trials or trials"
        )
    if cost.padding >= PADDING_HINT:
        size, pad = least_padding_chunk_size(sweep)
        if size != cost.chunk_size:
            lines.append(f"  padding: {cost.padding:.0%} of the work; chunk_size = {size} would pad {pad:.0%}")
    if cost.padding > WARN_PADDING:
        warnings.append(
            f"{cost.padding:.0%} of the simulated trials are padding (sweep.chunk_size={cost.chunk_size} is larger "
            "than the trials of a segment count); lower sweep.chunk_size"
        )
    return lines, warnings

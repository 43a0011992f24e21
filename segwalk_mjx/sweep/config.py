"""Sweep planning: a resolved sweep file expanded into cases, trials and chunks.

The sweep-file schema (sections, keys, defaults, allowed values) is described, and checked, in
:mod:`segwalk_mjx.sweep.schema`; this module turns what that check resolved into the plan below.

Enumeration (fixes ``trial_id`` and ``case_id``): segments (file order) x terrain kinds (file
order) x grid values (itertools.product over the grid parameters in ``PARAM_NAMES`` order, each
axis in file order); each case holds ``trials`` consecutive trial ids,
``trial_id = case_id * trials + k``. Random parameters of a trial are drawn, in ``PARAM_NAMES``
order, from ``np.random.default_rng([seed, trial_id + random_offset])`` (``random_ids``; the
trial's JAX key folds in the same id), so nothing depends on chunking, and a sweep of some of
another's cases reproduces their trials with ``random_offset`` = the first one's trial id.

Chunks: trials are grouped by segment count and trial duration (one compiled simulator each). Within a group the
first min(calibration_trials, trials) trials of every case (the case's calibration block) come
first, then all other trials in trial_id order; the sequence is cut into chunks of
``chunk_size``. A calibration block never straddles two chunks when it fits in one (the chunk
before it is closed early and padded instead), so a case's Phaser can be fitted as soon as the
chunk holding its block has been simulated. Blocks larger than ``chunk_size`` are streamed over
consecutive chunks, which then wait (in memory) until the block is complete.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tomllib
from pathlib import Path

import numpy as np

from segwalk_mjx.control.params import (
    PARAM_NAMES,
    PHYSICAL_PARAM_NAMES,
    ControllerParams,
    validate,
)
from segwalk_mjx.errors import ParameterError, SweepError, UserError  # re-exported: their old home
from segwalk_mjx.model.builder import PhysicsConfig, RobotConfig
from segwalk_mjx.sim.config import SimConfig
from segwalk_mjx.sweep.identity import is_default, physical_defaults, sweep_hash
from segwalk_mjx.sweep.schema import ParamSpec, resolve_sweep
from segwalk_mjx.sweep.trial_check import check_trials
from segwalk_mjx.terrain.kinds import TERRAIN_CODES, TERRAIN_NAMES

MAX_TRIALS_TOTAL = 100_000_000
# Every case is a Python object, a Phaser fit and a file; 100k cases take ~60 MB to plan.
# A common time block shorter than this: one compile per trial length instead (each block is a
# dispatch; below a second of simulated time per dispatch the host loop would start to show).
MIN_TIME_BLOCK_S = 1.0
MAX_CASES = 100_000


@dataclasses.dataclass(frozen=True)
class Case:
    case_id: int
    n_segments: int
    terrain: str
    grid: dict  # grid parameter name -> value
    first_trial: int
    trials: int
    duration_s: float  # s simulated per trial (terrain.duration_s, else sweep.duration_s)
    terrain_params: dict = dataclasses.field(default_factory=dict)  # terrain.params of this terrain

    @property
    def trial_ids(self) -> np.ndarray:
        return np.arange(self.first_trial, self.first_trial + self.trials, dtype=np.int64)

    def describe(self) -> str:
        grid = "".join(f", {k}={v:g}" for k, v in {**self.terrain_params, **self.grid}.items())
        return f"case {self.case_id}: segments={self.n_segments}, terrain={self.terrain}{grid}"


@dataclasses.dataclass(frozen=True)
class Chunk:
    chunk_id: int
    n_segments: int
    trial_ids: np.ndarray  # (<= chunk_size,) int64, not necessarily contiguous
    duration_s: float = 20.0  # s per trial, one value per chunk (one compiled rollout)

    @property
    def group(self) -> tuple[int, float]:
        return (self.n_segments, self.duration_s)

    def padded(self, size: int) -> np.ndarray:
        """Trial ids padded to ``size`` by repeating the last one."""
        ids = self.trial_ids
        return np.concatenate([ids, np.full(size - len(ids), ids[-1], dtype=ids.dtype)])


class Sweep:
    """A validated, resolved sweep. Build it with :func:`load_sweep` or :func:`sweep_from_dict`."""

    def __init__(self, resolved: dict, params: dict[str, ParamSpec], cases: list[Case], dropped: int):
        self.resolved = resolved
        self.params = params
        self.cases = cases
        self.dropped_cases = dropped
        s = resolved["sweep"]
        self.name: str = s["name"]
        self.seed: int = s["seed"]
        self.trials: int = s["trials"]
        self.random_offset: int = s["random_offset"]
        # "auto": the benchmarked GPU's plan until a run plans it (chunk_plan.plan_auto_chunks).
        self.chunk_size_auto: bool = s["chunk_size"] == "auto"
        self.chunk_size: int = 0 if self.chunk_size_auto else s["chunk_size"]
        self.duration_s: float = s["duration_s"]
        self.segments: list[int] = resolved["robot"]["segments"]
        self.terrains: list[str] = resolved["terrain"]["kinds"]
        self.metrics: dict = dict(resolved["metrics"])
        self.output: dict = dict(resolved["output"])
        cap = resolved["physics"]["contact_cap"]
        # physics.contact_cap per robot length (a table) or one for all; 0: none.
        self.contact_caps: dict[int, int] = (
            {n: cap.get(str(n), 0) for n in self.segments} if isinstance(cap, dict) else {n: cap for n in self.segments}
        )
        self.physics = PhysicsConfig(**{**resolved["physics"], "contact_cap": 0 if isinstance(cap, dict) else cap})
        self.calibration_count = min(self.metrics["calibration_trials"], self.trials)
        self._case_grid = {
            name: np.array([c.grid[name] for c in cases], dtype=np.float64)
            for name, p in params.items()
            if p.kind == "grid"
        }
        # Fixed parameters that a terrain overrides: the value per case.
        self._case_fixed = {
            name: np.array([c.terrain_params.get(name, p.values[0]) for c in cases], dtype=np.float64)
            for name, p in params.items()
            if p.kind == "fixed" and any(name in c.terrain_params for c in cases)
        }
        self._case_segments = np.array([c.n_segments for c in cases], dtype=np.int64)
        self._case_terrain = np.array([TERRAIN_CODES[c.terrain] for c in cases], dtype=np.int32)
        self._chunks: list[Chunk] | None = None
        self.chunk_plan = None  # the ChunkPlan behind an "auto" size
        if self.chunk_size_auto:
            from segwalk_mjx.sweep.chunk_plan import nominal_plan

            self.chunk_plan = nominal_plan(self)
            self.chunk_size = self.chunk_plan.chunk_size

    # ---- identity --------------------------------------------------------------------------------
    @property
    def hash(self) -> str:
        return sweep_hash(self.resolved)

    @property
    def n_trials(self) -> int:
        return len(self.cases) * self.trials

    def sim_config(self, n_segments: int, duration_s: float | None = None) -> SimConfig:
        """Rollout settings of one group (``duration_s`` None: the sweep's default duration)."""
        sim = self.resolved["sim"]
        return SimConfig(
            robot=RobotConfig(n_segments, physics=self.physics_for(n_segments)),
            duration=self.duration_s if duration_s is None else duration_s,
            obs_every=sim["obs_every"],
            control_decimation=sim["control_decimation"],
            heading_spread=sim["heading_spread"],
            max_speed=sim["max_speed"],
            per_trial_physics=self.per_trial_physics,
        )

    def physics_for(self, n_segments: int) -> PhysicsConfig:
        """The physics the robot of ``n_segments`` is built with (its own ``contact_cap``)."""
        return dataclasses.replace(self.physics, contact_cap=self.contact_caps.get(n_segments, 0))

    @property
    def per_trial_physics(self) -> bool:
        """Whether any trial's physical parameters differ from the model's defaults: only then
        are they batched model fields (SimConfig.per_trial_physics; otherwise results stay
        bit-identical to those of sweeps made before the parameters existed)."""
        defaults = physical_defaults(self.resolved)
        overridden = {n for table in self.resolved["terrain"]["params"].values() for n in table}
        return any(
            name in overridden
            or self.params[name].kind != "fixed"
            or not is_default(self.params[name].values[0], defaults[name])
            for name in PHYSICAL_PARAM_NAMES
        )

    # ---- trials ----------------------------------------------------------------------------------
    def case_of(self, trial_ids) -> np.ndarray:
        return np.asarray(trial_ids, dtype=np.int64) // self.trials

    def random_ids(self, trial_ids) -> np.ndarray:
        """The ids trials draw their randomness by: ``trial_id + random_offset``, int64."""
        return np.asarray(trial_ids, dtype=np.int64) + self.random_offset

    def trial_keys(self, trial_ids):
        """(B,) JAX keys of the trials (``rollout.trial_keys`` of their random ids)."""
        from segwalk_mjx.sim.rollout import trial_keys

        return trial_keys(self.seed, self.random_ids(trial_ids))

    def trial_params(self, trial_ids) -> dict[str, np.ndarray]:
        """float64 value of every ControllerParams field per trial, keyed by name."""
        ids = np.asarray(trial_ids, dtype=np.int64)
        cases = ids // self.trials
        out = {}
        uniform = [p for p in self.params.values() if p.kind == "uniform"]
        draws = {}
        if uniform:
            d = np.empty((len(ids), len(uniform)))
            for i, tid in enumerate(self.random_ids(ids)):
                rng = np.random.default_rng([self.seed, int(tid)])
                d[i] = [rng.uniform(p.values[0], p.values[1]) for p in uniform]
            draws = {p.name: d[:, j] for j, p in enumerate(uniform)}
        for name in PARAM_NAMES:
            p = self.params[name]
            if name in self._case_fixed:
                out[name] = self._case_fixed[name][cases]
            elif p.kind == "fixed":
                out[name] = np.full(len(ids), p.values[0], dtype=np.float64)
            elif p.kind == "grid":
                out[name] = self._case_grid[name][cases]
            else:
                out[name] = draws[name]
        return out

    def fixed_params(self, trial_ids: np.ndarray) -> dict[str, np.ndarray]:
        """Per-trial values of the fixed and grid parameters; uniform ones at their lower end."""
        cases = trial_ids // self.trials
        out = {}
        for name in PARAM_NAMES:
            p = self.params[name]
            if p.kind == "grid":
                out[name] = self._case_grid[name][cases]
            elif name in self._case_fixed:
                out[name] = self._case_fixed[name][cases]
            else:
                out[name] = np.full(len(trial_ids), p.values[0], dtype=np.float64)
        return out

    def trial_table(self, trial_ids) -> dict[str, np.ndarray]:
        """Identifying columns of the given trials (trial_id, seed, case_id, n_segments, terrain)."""
        ids = np.asarray(trial_ids, dtype=np.int64)
        cases = ids // self.trials
        return {
            "trial_id": ids,
            "seed": np.full(len(ids), self.seed, dtype=np.int64),
            "case_id": cases,
            "n_segments": self._case_segments[cases],
            "terrain": np.array([TERRAIN_NAMES[c] for c in self._case_terrain[cases]], dtype=object),
        }

    def terrain_codes(self, trial_ids) -> np.ndarray:
        return self._case_terrain[self.case_of(trial_ids)]

    def calibration_ids(self, case: Case) -> np.ndarray:
        return case.trial_ids[: self.calibration_count]

    def timeseries_ids(self, case: Case) -> np.ndarray:
        return case.trial_ids[: self.output["timeseries_trials"]]

    # ---- chunks ----------------------------------------------------------------------------------
    def groups(self) -> list[int]:
        """Segment counts that have at least one case, in enumeration order."""
        seen = []
        for c in self.cases:
            if c.n_segments not in seen:
                seen.append(c.n_segments)
        return seen

    def time_block(self, n_segments: int) -> int:
        """Observation samples per compiled time block of the ``n_segments`` rollouts.

        Several trial lengths (e.g. the paper's 20 s, 45 s hill and 70 s stairs) share one
        compiled block of their greatest common length, so a robot compiles once, not once per
        length (compiling costs more than a chunk on a GPU: docs/BENCHMARKS.md). 0 (one compiled
        rollout of the whole length) for a single length or a common block under
        ``MIN_TIME_BLOCK_S``.
        """
        configs = [self.sim_config(n, d) for n, d in self.group_keys() if n == n_segments]
        counts = sorted({c.n_samples for c in configs})
        if len(counts) < 2:
            return 0
        block = math.gcd(*counts)
        return block if block * configs[0].sample_dt >= MIN_TIME_BLOCK_S else 0

    def compiled_simulators(self) -> int:
        """Rollout programs the sweep compiles: one per robot length with a time block, else
        one per (robot length, trial length)."""
        return sum(1 if self.time_block(n) else len({d for m, d in self.group_keys() if m == n}) for n in self.groups())

    def group_keys(self) -> list[tuple[int, float]]:
        """(segment count, duration s) of every compiled rollout, in enumeration order."""
        seen = []
        for c in self.cases:
            if (c.n_segments, c.duration_s) not in seen:
                seen.append((c.n_segments, c.duration_s))
        return seen

    def chunks(self) -> list[Chunk]:
        if self._chunks is None:
            out = []
            for n, duration in self.group_keys():
                cases = [c for c in self.cases if c.n_segments == n and c.duration_s == duration]
                for ids in _group_layout(cases, self.calibration_count, self.chunk_size):
                    out.append(Chunk(len(out), n, np.asarray(ids, dtype=np.int64), duration))
            self._chunks = out
        return self._chunks

    def env_steps(self) -> int:
        """Physics steps of all chunks, padding included."""
        return sum(self.chunk_size * self.sim_config(*key).n_steps * k for key, k in self.group_chunk_counts().items())

    def group_chunk_counts(self) -> dict[tuple[int, float], int]:
        """Chunks per (segment count, duration) group, counted without listing trials: ``len`` of
        what :meth:`chunks` builds (a test holds the two together), so validate stays small."""
        if self._chunks is not None:
            return {key: sum(c.group == key for c in self._chunks) for key in self.group_keys()}
        return {
            (n, d): _group_chunk_count(
                [c for c in self.cases if c.n_segments == n and c.duration_s == d],
                self.calibration_count,
                self.chunk_size,
            )
            for n, d in self.group_keys()
        }

    def chunk_counts(self) -> dict[int, int]:
        """Chunks per segment count (summed over trial durations)."""
        out: dict[int, int] = {}
        for (n, _), k in self.group_chunk_counts().items():
            out[n] = out.get(n, 0) + k
        return out

    def n_chunks(self) -> int:
        return sum(self.chunk_counts().values())

    def summary(self) -> str:
        grid = {n: p for n, p in self.params.items() if p.kind == "grid"}
        rand = {n: p for n, p in self.params.items() if p.kind == "uniform"}
        per_group = self.chunk_counts()
        n_chunks = sum(per_group.values())
        lines = [
            f"sweep {self.name!r} (hash {self.hash[:12]}): valid",
            f"  segments {self.segments}; terrains {self.terrains}; duration {self.duration_s:g} s"
            + "".join(f" ({k} {v:g} s)" for k, v in self.resolved["terrain"]["duration_s"].items())
            + f"; seed {self.seed}",
            "  grid: "
            + (", ".join(f"{n} ({len(p.values)} values)" for n, p in grid.items()) if grid else "none")
            + "; random: "
            + (", ".join(f"{n} in [{p.values[0]:g}, {p.values[1]:g}]" for n, p in rand.items()) if rand else "none"),
            f"  cases {len(self.cases)}"
            + (f" ({self.dropped_cases} invalid grid combinations dropped)" if self.dropped_cases else "")
            + f"; trials per case {self.trials}; total trials {self.n_trials}",
            f"  chunks {n_chunks} of {self.chunk_size} trials"
            + "".join(f"; {n} segments: {k}" for n, k in per_group.items())
            + (f" (chunk_size auto: {self.chunk_plan.describe_nominal()})" if self.chunk_plan else ""),
            f"  compiled simulators {self.compiled_simulators()}; env-steps {self.env_steps():.3g} (incl. padding)",
        ]
        return "\n".join(lines)


def _group_layout(cases: list[Case], m: int, cs: int) -> list[list[int]]:
    """Chunk trial-id lists of one group: calibration blocks first, then the rest in order."""
    chunks: list[list[int]] = []
    cur: list[int] = []
    for case in cases:
        block = list(range(case.first_trial, case.first_trial + m))
        if m <= cs:
            if len(cur) + m > cs:
                chunks.append(cur)
                cur = []
            cur.extend(block)
            if len(cur) == cs:
                chunks.append(cur)
                cur = []
        else:  # blocks larger than a chunk: stream them (their chunks wait for the fit)
            for tid in block:
                cur.append(tid)
                if len(cur) == cs:
                    chunks.append(cur)
                    cur = []
    for case in cases:
        for tid in range(case.first_trial + m, case.first_trial + case.trials):
            cur.append(tid)
            if len(cur) == cs:
                chunks.append(cur)
                cur = []
    if cur:
        chunks.append(cur)
    return chunks


def _group_chunk_count(cases: list[Case], m: int, cs: int) -> int:
    """``len(_group_layout(cases, m, cs))`` in O(1): the same closing rules, counted."""
    k = len(cases)
    if k == 0:
        return 0
    trials = sum(c.trials for c in cases)
    if m > cs:  # streamed blocks: one unbroken sequence
        return -(-trials // cs)
    per = cs // m  # calibration blocks per chunk
    q, r = divmod(k, per)
    if per * m == cs:
        closed, open_ = q, r * m
    else:  # a chunk of `per` blocks closes only when the next block arrives
        closed, open_ = (q, r * m) if r else (q - 1, per * m)
    return closed + -(-(open_ + trials - k * m) // cs)


# ---------------------------------------------------------------------------------------------
# Loading and validation.


def load_sweep(path, *, trials: int | None = None, chunk_size: int | str | None = None) -> Sweep:
    """Read, validate and expand a sweep file; raise SweepError listing every problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise UserError(f"cannot read sweep file {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise UserError(
            f"sweep file {path} is not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start}); "
            "a sweep file is TOML, which must be UTF-8"
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepError([f"{path}: invalid TOML: {exc}"]) from None
    return sweep_from_dict(data, name_default=path.stem, trials=trials, chunk_size=chunk_size, source=str(path))


def sweep_from_dict(
    data: dict,
    *,
    name_default: str = "sweep",
    trials: int | None = None,
    chunk_size: int | str | None = None,
    source: str = "<sweep>",
) -> Sweep:
    """Validate and expand a sweep given as a dict (a parsed TOML file or a stored resolved sweep)."""
    resolved, specs = resolve_sweep(
        data, name_default=name_default, trials=trials, chunk_size=chunk_size, source=source
    )
    errors: list[str] = []
    cases, dropped = _expand_cases(resolved, specs, errors)
    if errors:
        raise SweepError(errors)
    sweep = Sweep(resolved, specs, cases, dropped)
    check_trials(sweep, errors)
    if errors:
        raise SweepError(errors)
    return sweep


def _expand_cases(resolved: dict, specs: dict[str, ParamSpec], errors: list[str]) -> tuple[list[Case], int]:
    s = resolved["sweep"]
    grid_names = [n for n in PARAM_NAMES if specs[n].kind == "grid"]
    n_combos = math.prod(len(specs[n].values) for n in grid_names)
    n_cases = len(resolved["robot"]["segments"]) * len(resolved["terrain"]["kinds"]) * n_combos
    if n_cases > MAX_CASES:
        axes = " x ".join(
            [f"{len(resolved['robot']['segments'])} segment counts", f"{len(resolved['terrain']['kinds'])} terrains"]
            + [f"{len(specs[n].values)} {n}" for n in grid_names]
        )
        errors.append(f"params: {axes} = {n_cases} cases, more than the allowed {MAX_CASES}; use fewer grid values")
        return [], 0
    if n_cases * s["trials"] > MAX_TRIALS_TOTAL:
        errors.append(
            f"sweep.trials: {n_cases} cases x {s['trials']} trials = {n_cases * s['trials']} trials, more than "
            f"the allowed {MAX_TRIALS_TOTAL}"
        )
        return [], 0
    combos = list(itertools.product(*[specs[n].values for n in grid_names]))
    keep = [True] * len(combos)
    if s["drop_invalid_cases"] and combos:
        base = {n: (p.values[0] if p.kind == "fixed" else 0.5 * sum(p.values)) for n, p in specs.items()}
        for i, combo in enumerate(combos):
            try:
                validate(ControllerParams(**{**base, **dict(zip(grid_names, combo, strict=True))}))
            except ParameterError:
                keep[i] = False
        if not any(keep):
            errors.append("sweep.drop_invalid_cases: every grid combination violates a parameter constraint")
            return [], 0
    combos_kept = [c for c, k in zip(combos, keep, strict=True) if k]
    cases = []
    for n in resolved["robot"]["segments"]:
        for terrain in resolved["terrain"]["kinds"]:
            for combo in combos_kept:
                cid = len(cases)
                duration = resolved["terrain"]["duration_s"].get(terrain, s["duration_s"])
                grid = dict(zip(grid_names, combo, strict=True))
                fixed = dict(resolved["terrain"]["params"].get(terrain, {}))
                cases.append(Case(cid, n, terrain, grid, cid * s["trials"], s["trials"], duration, fixed))
    dropped = (len(combos) - len(combos_kept)) * len(resolved["robot"]["segments"]) * len(resolved["terrain"]["kinds"])
    return cases, dropped

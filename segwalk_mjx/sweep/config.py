"""Sweep files: TOML schema, validation and expansion into cases, trials and chunks.

A sweep file (TOML, read with ``tomllib``) has these sections; every key is optional and the
defaults are listed. Unknown sections or keys are errors.

``[sweep]``
    ``name`` (str, default: file stem), ``description`` (str), ``seed`` (int in [0, 2**32),
    root seed, default 0), ``trials`` (int >= 1, trials per case, default 20), ``chunk_size``
    (int >= 1, trials simulated at once, default 256), ``duration_s`` (float in (0, 3600], default
    20), ``drop_invalid_cases`` (bool, default false: a grid combination that violates a
    parameter constraint, e.g. psi_thres >= psi_max, is an error; true: such cases are left out).
``[robot]``
    ``segments`` (int or list of int in [2, 32], default [3]); one compiled model per value.
``[physics]`` (-> ``PhysicsConfig``)
    ``timestep`` [1e-4, 0.01] s, ``iterations`` [1, 100], ``ls_iterations`` [1, 100], ``solver``
    newton|cg, ``cone`` pyramidal|elliptic, ``jacobian`` auto|dense|sparse, ``friction`` [0, 5].
``[sim]`` (-> ``SimConfig``)
    ``obs_every`` (int >= 1, physics steps per observation sample, a multiple of
    ``control_decimation``), ``control_decimation`` (int >= 1), ``heading_spread`` (rad, [0, pi]),
    ``max_speed`` (divergence threshold, > 0).
``[terrain]``
    ``kinds`` (list of names from ``TERRAIN_NAMES``, default ["flat"]); ``duration_s`` (table of
    terrain name -> seconds in (0, 3600], default {}: per-terrain trial length overriding
    ``sweep.duration_s``, e.g. long enough to cross the hill and the stairs); ``params`` (table of
    terrain name -> {parameter = number}, default {}: per-terrain values of fixed ``[params]``,
    e.g. the paper's larger T_rise and T_fall on very rough ground, line 219).
``[params]``
    Any ``ControllerParams`` field, the physical ones included (``foot_friction``, ``servo_kp``,
    ``servo_kv``, ``torque_limit``, ``flex_stiffness``, ``backbone_stiffness``, ``payload_kg``:
    per trial without recompiling; docs/MODEL.md); unnamed fields keep their defaults, and the
    default of ``foot_friction`` is ``physics.friction``. A value is one of
    ``0.5`` (fixed), ``[0.1, 0.2]`` (grid axis), ``{range = [lo, hi], n = K}`` (grid axis of K
    evenly spaced values, ends included) or ``{uniform = [lo, hi]}`` (drawn per trial).
``[metrics]``
    ``calibration_trials`` (int >= 1, default 8: the Phaser of a case is fitted on its first
    min(calibration_trials, trials) trials), ``phaser_order`` (int in [1, 20], default 6),
    ``transient_s`` (s, default 2), ``lock_threshold_rad`` (default 0.3), ``hold_periods`` (default
    3), ``steady_periods`` (default 3), ``phase_backend`` (numpy|jax, default numpy: float64 on the
    host, deterministic and compiled never).
``[output]``
    ``timeseries_trials`` (int >= 0, default 4: trials per case whose time series are kept),
    ``timeseries_every`` (int >= 1, default 1: keep every k-th observation sample).

Enumeration (fixes ``trial_id`` and ``case_id``): segments (file order) x terrain kinds (file
order) x grid values (itertools.product over the grid parameters in ``PARAM_NAMES`` order, each
axis in file order); each case holds ``trials`` consecutive trial ids,
``trial_id = case_id * trials + k``. Random parameters of a trial are drawn, in ``PARAM_NAMES``
order, from ``np.random.default_rng([seed, trial_id])``, so nothing depends on chunking.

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
import hashlib
import itertools
import json
import math
import re
import tomllib
from pathlib import Path

import numpy as np

from segwalk_mjx.control.params import PARAM_NAMES, PHYSICAL_PARAM_NAMES, RANGE_TEXT, ControllerParams, validate
from segwalk_mjx.errors import ParameterError, SweepError, UserError  # re-exported: their old home
from segwalk_mjx.metrics import gait
from segwalk_mjx.metrics.phaser import DEFAULT_ORDER
from segwalk_mjx.model.builder import MAX_SEGMENTS, PhysicsConfig, RobotConfig
from segwalk_mjx.sim.config import SimConfig
from segwalk_mjx.terrain.kinds import TERRAIN_CODES, TERRAIN_NAMES

try:  # constant bounds of the parameters, for per-field messages before the per-trial check
    from segwalk_mjx.control.params import _RANGES as _PARAM_RANGES
except ImportError:  # pragma: no cover - the per-trial check alone still catches everything
    _PARAM_RANGES = {}

SCHEMA_VERSION = 1
MAX_SEED = 2**32 - 1
MAX_TRIALS_TOTAL = 100_000_000
# Every case is a Python object, a Phaser fit and a file; 100k cases take ~60 MB to plan.
MAX_CASES = 100_000
# Above this many trials, uniform parameters are checked on their ranges, not on every draw
# (a draw costs ~20 us in Python; the range check is exact for the pairwise bounds of params).
MAX_TRIALS_DRAW_CHECK = 100_000


# ---------------------------------------------------------------------------------------------
# Schema.

_PHYS_DEFAULTS = PhysicsConfig()
_SIM_DEFAULTS = SimConfig()

# key -> (kind, default); kinds: int, float, str, bool, or a callable checker for special keys.
_SCHEMA: dict[str, dict[str, tuple[str, object]]] = {
    "sweep": {
        "name": ("str", None),
        "description": ("str", ""),
        "seed": ("int", 0),
        "trials": ("int", 20),
        "chunk_size": ("int", 256),
        "duration_s": ("float", 20.0),
        "drop_invalid_cases": ("bool", False),
    },
    "robot": {"segments": ("int_list", [3])},
    "physics": {
        "timestep": ("float", _PHYS_DEFAULTS.timestep),
        "iterations": ("int", _PHYS_DEFAULTS.iterations),
        "ls_iterations": ("int", _PHYS_DEFAULTS.ls_iterations),
        "solver": ("str", _PHYS_DEFAULTS.solver),
        "cone": ("str", _PHYS_DEFAULTS.cone),
        "jacobian": ("str", _PHYS_DEFAULTS.jacobian),
        "friction": ("float", _PHYS_DEFAULTS.friction),
    },
    "sim": {
        "obs_every": ("int", _SIM_DEFAULTS.obs_every),
        "control_decimation": ("int", _SIM_DEFAULTS.control_decimation),
        "heading_spread": ("float", _SIM_DEFAULTS.heading_spread),
        "max_speed": ("float", _SIM_DEFAULTS.max_speed),
    },
    "terrain": {"kinds": ("str_list", ["flat"]), "duration_s": ("float_table", {}), "params": ("param_table", {})},
    "params": {name: ("param", getattr(ControllerParams(), name)) for name in PARAM_NAMES},
    "metrics": {
        "calibration_trials": ("int", gait.DEFAULT_CALIBRATION_TRIALS),
        "phaser_order": ("int", DEFAULT_ORDER),
        "transient_s": ("float", gait.DEFAULT_TRANSIENT_S),
        "lock_threshold_rad": ("float", gait.DEFAULT_LOCK_THRESHOLD_RAD),
        "hold_periods": ("float", gait.DEFAULT_HOLD_PERIODS),
        "steady_periods": ("float", gait.DEFAULT_STEADY_PERIODS),
        "phase_backend": ("str", "numpy"),
    },
    "output": {"timeseries_trials": ("int", 4), "timeseries_every": ("int", 1)},
}
SECTIONS = tuple(_SCHEMA)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _type_name(v) -> str:
    return {bool: "boolean", int: "integer", float: "float", str: "string", list: "array", dict: "table"}.get(
        type(v), type(v).__name__
    )


def _show(v) -> str:
    return json.dumps(v) if isinstance(v, (str, list, dict, bool)) else repr(v)


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One controller parameter of a sweep: fixed, a grid axis, or uniform per trial."""

    name: str
    kind: str  # "fixed" | "grid" | "uniform"
    values: tuple[float, ...]  # fixed: (v,); grid: the axis; uniform: (lo, hi)
    source: object  # normalised TOML form (number, list, {range, n} or {uniform})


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
        self.chunk_size: int = s["chunk_size"]
        self.duration_s: float = s["duration_s"]
        self.segments: list[int] = resolved["robot"]["segments"]
        self.terrains: list[str] = resolved["terrain"]["kinds"]
        self.metrics: dict = dict(resolved["metrics"])
        self.output: dict = dict(resolved["output"])
        self.physics = PhysicsConfig(**resolved["physics"])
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
            robot=RobotConfig(n_segments, physics=self.physics),
            duration=self.duration_s if duration_s is None else duration_s,
            obs_every=sim["obs_every"],
            control_decimation=sim["control_decimation"],
            heading_spread=sim["heading_spread"],
            max_speed=sim["max_speed"],
            per_trial_physics=self.per_trial_physics,
        )

    @property
    def per_trial_physics(self) -> bool:
        """Whether any trial's physical parameters differ from the model's defaults: only then
        are they batched model fields (SimConfig.per_trial_physics; otherwise results stay
        bit-identical to those of sweeps made before the parameters existed)."""
        defaults = _physical_defaults(self.resolved)
        overridden = {n for table in self.resolved["terrain"]["params"].values() for n in table}
        return any(
            name in overridden or self.params[name].kind != "fixed" or self.params[name].values[0] != defaults[name]
            for name in PHYSICAL_PARAM_NAMES
        )

    # ---- trials ----------------------------------------------------------------------------------
    def case_of(self, trial_ids) -> np.ndarray:
        return np.asarray(trial_ids, dtype=np.int64) // self.trials

    def trial_params(self, trial_ids) -> dict[str, np.ndarray]:
        """float64 value of every ControllerParams field per trial, keyed by name."""
        ids = np.asarray(trial_ids, dtype=np.int64)
        cases = ids // self.trials
        out = {}
        uniform = [p for p in self.params.values() if p.kind == "uniform"]
        draws = {}
        if uniform:
            d = np.empty((len(ids), len(uniform)))
            for i, tid in enumerate(ids):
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
            + "".join(f"; {n} segments: {k}" for n, k in per_group.items()),
            f"  compiled simulators {len(self.group_keys())}; env-steps {self.env_steps():.3g} (incl. padding)",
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


def sweep_hash(resolved: dict) -> str:
    text = json.dumps(
        {"schema": SCHEMA_VERSION, **_without_later_defaults(resolved)}, sort_keys=True, separators=(",", ":")
    )
    return hashlib.sha256(text.encode()).hexdigest()


def _without_later_defaults(resolved: dict) -> dict:
    """``resolved`` less the keys added to the schema later that hold their defaults, so that a
    sweep made before a key existed keeps its hash (and its results directory stays resumable)."""
    later = {"terrain": {"params": {}}, "params": _physical_defaults(resolved)}
    out = dict(resolved)
    for section, defaults in later.items():
        if section in out:
            out[section] = {k: v for k, v in out[section].items() if k not in defaults or v != defaults[k]}
    return out


def _physical_defaults(resolved: dict) -> dict[str, float]:
    """Default value of each physical parameter in a sweep (foot friction: ``physics.friction``)."""
    defaults = {name: getattr(ControllerParams(), name) for name in PHYSICAL_PARAM_NAMES}
    defaults["foot_friction"] = resolved.get("physics", {}).get("friction", defaults["foot_friction"])
    return defaults


# ---------------------------------------------------------------------------------------------
# Loading and validation.


def load_sweep(path, *, trials: int | None = None, chunk_size: int | None = None) -> Sweep:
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
    chunk_size: int | None = None,
    source: str = "<sweep>",
) -> Sweep:
    """Validate and expand a sweep given as a dict (a parsed TOML file or a stored resolved sweep)."""
    errors: list[str] = []
    data = json.loads(json.dumps(data, default=str))  # deep copy; TOML dates become strings
    if not isinstance(data, dict):
        raise SweepError([f"{source}: a sweep must be a table"])
    for section in data:
        if section not in _SCHEMA:
            errors.append(f"unknown section [{section}]; allowed sections: {', '.join(SECTIONS)}")
        elif not isinstance(data[section], dict):
            errors.append(f"[{section}] must be a table, got {_type_name(data[section])}")
    overrides = {}
    if trials is not None:
        overrides["trials"] = trials
    if chunk_size is not None:
        overrides["chunk_size"] = chunk_size
    resolved: dict = {}
    specs: dict[str, ParamSpec] = {}
    bad: set[str] = set()  # fields of the wrong type: their range checks are skipped
    for section, keys in _SCHEMA.items():
        given = data.get(section, {})
        if not isinstance(given, dict):
            given = {}
        if section == "sweep":
            given = {**given, **overrides}
        for key in given:
            if key not in keys:
                allowed = ", ".join(keys) if section != "params" else "the ControllerParams fields " + ", ".join(keys)
                errors.append(f"unknown key {section}.{key}; allowed: {allowed}")
        out = {}
        for key, (kind, default) in keys.items():
            field = f"{section}.{key}"
            if key in overrides and section == "sweep":
                field = f"{field} (--{key.replace('_', '-')})"
            if kind == "param":
                if key == "foot_friction" and _is_num(resolved["physics"]["friction"]):
                    default = resolved["physics"]["friction"]  # the friction the model is built with
                spec = _parse_param(key, given.get(key, default), key in given, errors)
                specs[key] = spec
                out[key] = spec.source
                continue
            value = given.get(key, default)
            if value is None and key == "name":
                value = name_default
            before = len(errors)
            out[key] = _check_type(field, kind, value, errors)
            if len(errors) > before:
                bad.add(f"{section}.{key}")
        resolved[section] = out
    _check_ranges(resolved, errors, bad)
    if errors:
        raise SweepError(errors)
    cases, dropped = _expand_cases(resolved, specs, errors)
    if errors:
        raise SweepError(errors)
    sweep = Sweep(resolved, specs, cases, dropped)
    _check_trials(sweep, errors)
    if errors:
        raise SweepError(errors)
    return sweep


def _check_type(field: str, kind: str, value, errors: list[str]):
    ok = {
        "int": _is_int(value),
        "float": _is_num(value),
        "str": isinstance(value, str),
        "bool": isinstance(value, bool),
    }
    if kind in ok:
        if not ok[kind]:
            want = {"int": "an integer", "float": "a number", "str": "a string", "bool": "true or false"}[kind]
            errors.append(f"{field}={_show(value)} has type {_type_name(value)}; expected {want}")
            return value
        if kind == "float":
            if not math.isfinite(value):
                errors.append(f"{field}={value!r} is not finite; expected a finite number")
            return float(value)
        return value
    if kind == "int_list":
        items = value if isinstance(value, list) else [value]
        if not items or not all(_is_int(v) for v in items):
            errors.append(f"{field}={_show(value)} must be an integer or a non-empty array of integers")
        return list(items)
    if kind == "float_table":
        if not isinstance(value, dict) or not all(_is_num(v) and math.isfinite(v) for v in value.values()):
            errors.append(f"{field}={_show(value)} must be a table of finite numbers, e.g. {{hill = 40.0}}")
            return value if isinstance(value, dict) else {}
        return {k: float(v) for k, v in value.items()}
    if kind == "param_table":
        shape = "a table of terrain -> {parameter = number}, e.g. {hill = {t_rise = 0.3}}"
        if not isinstance(value, dict) or not all(
            isinstance(t, dict) and all(_is_num(v) and math.isfinite(v) for v in t.values()) for t in value.values()
        ):
            errors.append(f"{field}={_show(value)} must be {shape}")
            return {}
        return {k: {n: float(v) for n, v in t.items()} for k, t in value.items()}
    if kind == "str_list":
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            errors.append(f"{field}={_show(value)} must be a non-empty array of strings")
            return value if isinstance(value, list) else [value]
        return list(value)
    raise AssertionError(kind)


def _parse_param(name: str, value, given: bool, errors: list[str]) -> ParamSpec:
    field = f"params.{name}"
    forms = "a number, an array of numbers, {range = [lo, hi], n = K} or {uniform = [lo, hi]}"

    def bad(msg):
        errors.append(f"{field}={_show(value)} {msg}; expected {forms}")
        return ParamSpec(name, "fixed", (0.0,), 0.0)

    if _is_num(value):
        if not math.isfinite(value):
            return bad("is not finite")
        spec = ParamSpec(name, "fixed", (float(value),), float(value))
    elif isinstance(value, list):
        if not value or not all(_is_num(v) for v in value):
            return bad("must be a non-empty array of numbers")
        if not all(math.isfinite(v) for v in value):
            return bad("holds a non-finite value")
        if len(set(map(float, value))) != len(value):
            return bad("repeats a value")
        vals = tuple(float(v) for v in value)
        spec = ParamSpec(name, "grid", vals, list(vals))
    elif isinstance(value, dict):
        keys = set(value)
        if keys == {"range", "n"}:
            rng, n = value["range"], value["n"]
            if not (isinstance(rng, list) and len(rng) == 2 and all(_is_num(v) and math.isfinite(v) for v in rng)):
                return bad("has range not an array [lo, hi] of two finite numbers")
            if not _is_int(n) or n < 1:
                return bad("has n not an integer >= 1")
            lo, hi = float(rng[0]), float(rng[1])
            if n > 1 and not lo < hi:
                return bad("has range with lo >= hi")
            vals = tuple(float(v) for v in np.linspace(lo, hi, n)) if n > 1 else (lo,)
            spec = ParamSpec(name, "grid", vals, {"range": [lo, hi], "n": n})
        elif keys == {"uniform"}:
            rng = value["uniform"]
            if not (isinstance(rng, list) and len(rng) == 2 and all(_is_num(v) and math.isfinite(v) for v in rng)):
                return bad("has uniform not an array [lo, hi] of two finite numbers")
            lo, hi = float(rng[0]), float(rng[1])
            if not lo < hi:
                return bad("has uniform with lo >= hi")
            spec = ParamSpec(name, "uniform", (lo, hi), {"uniform": [lo, hi]})
        else:
            return bad("is a table with keys " + ", ".join(sorted(keys) or ["none"]))
    else:
        return bad(f"has type {_type_name(value)}")
    # Constant bounds per value (relative bounds are checked per trial later).
    if name in _PARAM_RANGES:
        lo_b, lo_open, hi_b, hi_open = _PARAM_RANGES[name]
        for v in spec.values:
            low_bad = isinstance(lo_b, (int, float)) and (v <= lo_b if lo_open else v < lo_b)
            high_bad = isinstance(hi_b, (int, float)) and (v >= hi_b if hi_open else v > hi_b)
            if low_bad or high_bad:
                errors.append(f"{field}={v:g} outside allowed range {RANGE_TEXT[name]}")
                break
    return spec


def _check_ranges(resolved: dict, errors: list[str], bad: set[str]):
    """Range checks of every field whose type is right (``bad`` lists the others)."""

    def ok(*fields):
        return not any(f in bad for f in fields)

    s = resolved["sweep"]
    if ok("sweep.name") and s["name"] == "":
        errors.append('sweep.name="" must not be empty')
    if ok("sweep.seed") and not 0 <= s["seed"] <= MAX_SEED:
        errors.append(f"sweep.seed={s['seed']} outside allowed range [0, {MAX_SEED}]")
    if ok("sweep.trials") and s["trials"] < 1:
        errors.append(f"sweep.trials={s['trials']} must be an integer >= 1")
    if ok("sweep.chunk_size") and s["chunk_size"] < 1:
        errors.append(f"sweep.chunk_size={s['chunk_size']} must be an integer >= 1")
    if ok("sweep.duration_s") and not 0 < s["duration_s"] <= 3600:
        errors.append(f"sweep.duration_s={s['duration_s']:g} outside allowed range (0, 3600] s")
    if ok("robot.segments"):
        segs = resolved["robot"]["segments"]
        for n in segs:
            if not 2 <= n <= MAX_SEGMENTS:
                errors.append(f"robot.segments={n} outside allowed range: integers in [2, {MAX_SEGMENTS}]")
        if len(set(segs)) != len(segs):
            errors.append(f"robot.segments={segs} repeats a value")
    if ok("terrain.kinds"):
        kinds = resolved["terrain"]["kinds"]
        for k in kinds:
            if k not in TERRAIN_NAMES:
                errors.append(f"terrain.kinds: {k!r} is not a terrain; allowed: {', '.join(TERRAIN_NAMES)}")
        if len(set(kinds)) != len(kinds):
            errors.append(f"terrain.kinds={kinds} repeats a terrain")
    if ok("terrain.duration_s"):
        for k, v in resolved["terrain"]["duration_s"].items():
            if k not in TERRAIN_NAMES:
                errors.append(f"terrain.duration_s: {k!r} is not a terrain; allowed: {', '.join(TERRAIN_NAMES)}")
            elif not 0 < v <= 3600:
                errors.append(f"terrain.duration_s.{k}={v:g} outside allowed range (0, 3600] s")
    if ok("terrain.params", "terrain.kinds"):
        _check_terrain_params(resolved, errors)
    for key, value in resolved["physics"].items():  # one field at a time: every message
        if ok(f"physics.{key}"):
            try:
                PhysicsConfig(**{key: value})
            except (ValueError, TypeError) as exc:
                errors.append(str(exc))
    sim = resolved["sim"]
    if ok("sim.obs_every") and sim["obs_every"] < 1:
        errors.append(f"sim.obs_every={sim['obs_every']} must be an integer >= 1")
    if ok("sim.control_decimation") and sim["control_decimation"] < 1:
        errors.append(f"sim.control_decimation={sim['control_decimation']} must be an integer >= 1")
    elif ok("sim.obs_every", "sim.control_decimation") and sim["obs_every"] % sim["control_decimation"]:
        errors.append(
            f"sim.obs_every={sim['obs_every']} must be a multiple of sim.control_decimation={sim['control_decimation']}"
        )
    if ok("sim.heading_spread") and not 0 <= sim["heading_spread"] <= math.pi:
        errors.append(f"sim.heading_spread={sim['heading_spread']:g} outside allowed range [0, pi] rad")
    if ok("sim.max_speed") and not sim["max_speed"] > 0:
        errors.append(f"sim.max_speed={sim['max_speed']:g} must be > 0")
    met = resolved["metrics"]
    if ok("metrics.calibration_trials") and met["calibration_trials"] < 1:
        errors.append(f"metrics.calibration_trials={met['calibration_trials']} must be an integer >= 1")
    if ok("metrics.phaser_order") and not 1 <= met["phaser_order"] <= 20:
        errors.append(f"metrics.phaser_order={met['phaser_order']} outside allowed range [1, 20]")
    for key in ("lock_threshold_rad", "hold_periods", "steady_periods"):
        if ok(f"metrics.{key}") and not met[key] > 0:
            errors.append(f"metrics.{key}={met[key]:g} must be > 0")
    if ok("metrics.phase_backend") and met["phase_backend"] not in ("numpy", "jax"):
        errors.append(f"metrics.phase_backend={met['phase_backend']!r} not in ('numpy', 'jax')")
    if ok("metrics.transient_s") and met["transient_s"] < 0:
        errors.append(f"metrics.transient_s={met['transient_s']:g} must be >= 0")
    elif not errors and not bad:
        sample_dt = resolved["physics"]["timestep"] * sim["obs_every"]
        shortest = min([s["duration_s"], *resolved["terrain"]["duration_s"].values()])
        n_samples = max(1, int(round(shortest / sample_dt)))
        steady = np.sum((np.arange(n_samples) + 1) * sample_dt >= met["transient_s"])
        if steady < 2:
            errors.append(
                f"metrics.transient_s={met['transient_s']:g} leaves {steady} observation samples of the "
                f"{shortest:g} s trial; allowed [0, {shortest - 2 * sample_dt:g}] s "
                f"(at least 2 samples of {sample_dt:g} s after the transient)"
            )
    out = resolved["output"]
    if ok("output.timeseries_trials") and out["timeseries_trials"] < 0:
        errors.append(f"output.timeseries_trials={out['timeseries_trials']} must be an integer >= 0")
    if ok("output.timeseries_every") and out["timeseries_every"] < 1:
        errors.append(f"output.timeseries_every={out['timeseries_every']} must be an integer >= 1")


def _check_terrain_params(resolved: dict, errors: list[str]):
    """Per-terrain values: a terrain of the sweep, a fixed parameter, inside its constant bounds."""
    for terrain, values in resolved["terrain"]["params"].items():
        where = f"terrain.params.{terrain}"
        if terrain not in resolved["terrain"]["kinds"]:
            errors.append(f"{where}: {terrain!r} is not in terrain.kinds {resolved['terrain']['kinds']}")
            continue
        for name, v in values.items():
            if name not in PARAM_NAMES:
                errors.append(
                    f"unknown key {where}.{name}; allowed: the ControllerParams fields {', '.join(PARAM_NAMES)}"
                )
                continue
            source = resolved["params"][name]
            if not _is_num(source):
                errors.append(
                    f"{where}.{name}: params.{name}={_show(source)} is a grid axis or drawn per trial; "
                    "a per-terrain value replaces only a fixed parameter"
                )
                continue
            messages: list[str] = []
            _parse_param(name, v, True, messages)
            errors.extend(m.replace(f"params.{name}=", f"{where}.{name}=", 1) for m in messages)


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


_VALIDATE_MSG = re.compile(r"^(?P<name>\w+)=(?P<value>\S+)(?: \(trial (?P<trial>\d+)\))?(?P<rest>.*)$")


def _check_trials(sweep: Sweep, errors: list[str]):
    """``validate`` on the parameters of every resolved trial; one message per field.

    Bounded in memory and time at any size: trials are checked in blocks; without uniform
    parameters the first trial of a case stands for all of its trials; above
    MAX_TRIALS_DRAW_CHECK trials, uniform parameters that enter a bound relative to another
    parameter are checked at the ends of their ranges (their fixed bounds were checked already).
    """
    block = 65_536
    found: dict[str, str] = {}
    uniform = [p.name for p in sweep.params.values() if p.kind == "uniform"]
    if not uniform or sweep.n_trials > MAX_TRIALS_DRAW_CHECK:
        firsts = np.array([c.first_trial for c in sweep.cases], dtype=np.int64)
        relative = {n for n, (lo, _, hi, _) in _PARAM_RANGES.items() if isinstance(lo, str) or isinstance(hi, str)}
        relative |= {b.lstrip("-") for lo, _, hi, _ in _PARAM_RANGES.values() for b in (lo, hi) if isinstance(b, str)}
        ends = [n for n in uniform if n in relative]
        corners = np.array(list(itertools.product((0, 1), repeat=len(ends))), dtype=np.int64).reshape(
            2 ** len(ends), -1
        )
        per = max(1, block // len(corners))
        for start in range(0, len(firsts), per):
            ids = np.repeat(firsts[start : start + per], len(corners))
            values = _fixed_params(sweep, ids)
            for j, name in enumerate(ends):
                lo, hi = sweep.params[name].values
                top = np.nextafter(hi, lo)  # a draw is in [lo, hi)
                values[name] = np.where(np.tile(corners[:, j], len(ids) // len(corners)) == 1, top, lo)

            def where(k, ids=ids):
                tid = int(ids[k])
                case = sweep.cases[tid // sweep.trials].describe()
                return (
                    f" (case {case[5:]}, a uniform parameter at an end of its range)"
                    if ends
                    else f" (trial_id {tid}, {case})"
                )

            _collect(values, where, found)
    else:
        for start in range(0, sweep.n_trials, block):
            ids = np.arange(start, min(start + block, sweep.n_trials), dtype=np.int64)

            def where(k, ids=ids):
                tid = int(ids[k])
                return f" (trial_id {tid}, {sweep.cases[tid // sweep.trials].describe()})"

            _collect(sweep.trial_params(ids), where, found)
    hint = ""
    if not sweep.resolved["sweep"]["drop_invalid_cases"] and any(p.kind == "grid" for p in sweep.params.values()):
        hint = "; set sweep.drop_invalid_cases = true to leave invalid grid combinations out"
    for name in [*PARAM_NAMES, *sorted(set(found) - set(PARAM_NAMES))]:
        if name in found:
            errors.append(found[name] + hint if name in PARAM_NAMES else found[name])


def _fixed_params(sweep: Sweep, trial_ids: np.ndarray) -> dict[str, np.ndarray]:
    """Per-trial values of the fixed and grid parameters; uniform ones at their lower end."""
    cases = trial_ids // sweep.trials
    out = {}
    for name in PARAM_NAMES:
        p = sweep.params[name]
        if p.kind == "grid":
            out[name] = sweep._case_grid[name][cases]
        elif name in sweep._case_fixed:
            out[name] = sweep._case_fixed[name][cases]
        else:
            out[name] = np.full(len(trial_ids), p.values[0], dtype=np.float64)
    return out


def _collect(values: dict[str, np.ndarray], where, found: dict[str, str]):
    """Validate one block of trials; keep the first message per field in ``found``."""
    try:
        validate(ControllerParams(**values))
    except ParameterError as exc:
        for part in str(exc).split("; "):
            m = _VALIDATE_MSG.match(part)
            if not m:
                found.setdefault(f"~{part}", f"params: {part}")
                continue
            at = where(int(m["trial"])) if m["trial"] is not None else ""
            found.setdefault(m["name"], f"params.{m['name']}={m['value']}{at}{m['rest']}")

"""Sweep files: the TOML schema and the checks of every field's type and range.


A sweep file (TOML, read with ``tomllib``) has these sections; every key is optional and the
defaults are listed. Unknown sections or keys are errors.

``[sweep]``
    ``name`` (str, default: file stem), ``description`` (str), ``seed`` (int in [0, 2**32),
    root seed, default 0), ``trials`` (int >= 1, trials per case, default 20), ``chunk_size``
    (int >= 1, trials simulated at once, or "auto", the default: picked from the device's free
    memory when the run starts, :mod:`segwalk_mjx.sweep.chunk_plan`), ``duration_s`` (float in (0, 3600], default
    20), ``drop_invalid_cases`` (bool, default false: a grid combination that violates a
    parameter constraint, e.g. psi_thres >= psi_max, is an error; true: such cases are left out),
    ``random_offset`` (int in [0, 2**31), default 0: trial i draws its terrain, initial phases,
    pose and random parameters as trial i + random_offset would, so a sweep of some of another
    sweep's cases reproduces their trials and Phaser calibration blocks: the 3-segment half of
    ``paper.toml`` on its own is ``random_offset = 5000``).
``[robot]``
    ``segments`` (int or list of int in [2, 32], default [3]); one compiled model per value.
``[physics]`` (-> ``PhysicsConfig``)
    ``timestep`` [1e-4, 0.01] s, ``iterations`` [1, 100], ``ls_iterations`` [1, 100], ``solver``
    newton|cg, ``cone`` pyramidal|elliptic, ``jacobian`` auto|dense|sparse, ``friction`` [0, 5],
    ``contact_cap`` (int in [0, 10000], default 0 = none: MJX's ``max_contact_points``, the deepest
    terrain contacts kept per step; trials where it may have dropped a touching contact get
    ``contact_cap_hit`` in ``trials.parquet``; or a table of robot length -> cap, e.g.
    ``{8 = 32}``, lengths not named uncapped: a cap's speed differs with the robot, 1.31x at 8
    segments and 0.93x at 3 at batch 1,000, docs/BENCHMARKS.md).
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
    per trial without recompiling; docs/MODEL.md) and the terrain shape ones (``rough_z_scale``,
    ``rough_corr_length``, ``hill_slope_deg``, ``stair_riser``); unnamed fields keep their defaults, and the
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
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from segwalk_mjx.control.params import PARAM_NAMES, RANGE_TEXT, ControllerParams
from segwalk_mjx.errors import SweepError
from segwalk_mjx.metrics import gait
from segwalk_mjx.metrics.phaser import DEFAULT_ORDER
from segwalk_mjx.model.builder import MAX_SEGMENTS, PhysicsConfig
from segwalk_mjx.sim.config import SimConfig
from segwalk_mjx.terrain.kinds import TERRAIN_NAMES

try:  # constant bounds of the parameters, for per-field messages before the per-trial check
    from segwalk_mjx.control.params import _RANGES as _PARAM_RANGES
except ImportError:  # pragma: no cover - the per-trial check alone still catches everything
    _PARAM_RANGES = {}

SCHEMA_VERSION = 1
MAX_SEED = 2**32 - 1
MAX_RANDOM_OFFSET = 2**31 - 1  # trial keys fold in trial_id + offset as uint32


_PHYS_DEFAULTS = PhysicsConfig()
_SIM_DEFAULTS = SimConfig()

# key -> (kind, default); kinds: int, float, str, bool, or a callable checker for special keys.
_SCHEMA: dict[str, dict[str, tuple[str, object]]] = {
    "sweep": {
        "name": ("str", None),
        "description": ("str", ""),
        "seed": ("int", 0),
        "trials": ("int", 20),
        "chunk_size": ("int_or_auto", "auto"),
        "duration_s": ("float", 20.0),
        "drop_invalid_cases": ("bool", False),
        "random_offset": ("int", 0),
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
        "contact_cap": ("int_or_length_table", _PHYS_DEFAULTS.contact_cap),
        "flex_armature": ("float", _PHYS_DEFAULTS.flex_armature),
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


def resolve_sweep(
    data: dict, *, name_default: str, trials: int | None, chunk_size: int | str | None, source: str
) -> tuple[dict, dict[str, ParamSpec]]:
    """Check ``data`` against the schema: the resolved sections (every key, defaults filled in)
    and the spec of every controller parameter; raise SweepError listing every problem."""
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
    return resolved, specs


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
    if kind == "int_or_auto":
        if value != "auto" and not _is_int(value):
            errors.append(f'{field}={_show(value)} has type {_type_name(value)}; expected an integer >= 1 or "auto"')
        return value
    if kind == "int_or_length_table":
        if isinstance(value, dict):
            if not all(_is_int(v) for v in value.values()):
                errors.append(f"{field}={_show(value)} must be a table of robot length -> integer, e.g. {{8 = 32}}")
            return dict(value)
        if not _is_int(value):
            errors.append(
                f"{field}={_show(value)} has type {_type_name(value)}; expected an integer or a table of robot "
                "length -> integer, e.g. {8 = 32}"
            )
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


def _check_length_table(key: str, table: dict, segments: list[int] | None, errors: list[str]):
    """A physics field given per robot length ({"8": 32}): every key one of ``robot.segments``,
    every value as the plain field allows it."""
    for length, value in table.items():
        if not length.isdigit() or (segments is not None and int(length) not in segments):
            errors.append(
                f"physics.{key}: {length!r} is not a robot length of this sweep; allowed: "
                + ", ".join(str(n) for n in segments or [])
            )
            continue
        try:
            PhysicsConfig(**{key: value})
        except (ValueError, TypeError) as exc:
            errors.append(f"{exc} (robot length {length})")


def _check_ranges(resolved: dict, errors: list[str], bad: set[str]):
    """Range checks of every field whose type is right (``bad`` lists the others)."""

    def ok(*fields):
        return not any(f in bad for f in fields)

    s = resolved["sweep"]
    if ok("sweep.name") and s["name"] == "":
        errors.append('sweep.name="" must not be empty')
    if ok("sweep.seed") and not 0 <= s["seed"] <= MAX_SEED:
        errors.append(f"sweep.seed={s['seed']} outside allowed range [0, {MAX_SEED}]")
    if ok("sweep.random_offset") and not 0 <= s["random_offset"] <= MAX_RANDOM_OFFSET:
        errors.append(f"sweep.random_offset={s['random_offset']} outside allowed range [0, {MAX_RANDOM_OFFSET}]")
    if ok("sweep.trials") and s["trials"] < 1:
        errors.append(f"sweep.trials={s['trials']} must be an integer >= 1")
    if ok("sweep.chunk_size") and s["chunk_size"] != "auto" and s["chunk_size"] < 1:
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
        if not ok(f"physics.{key}"):
            continue
        if _SCHEMA["physics"][key][0] == "int_or_length_table" and isinstance(value, dict):
            _check_length_table(key, value, resolved["robot"]["segments"] if ok("robot.segments") else None, errors)
            continue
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

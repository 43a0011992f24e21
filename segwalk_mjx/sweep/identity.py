"""What a sweep is, for its results directory: the hash of its resolved sweep file.

A results directory records the hash it was made for; ``segwalk resume`` continues it only under
the same hash. Keys added to the schema later are left out of the hash while they hold their
defaults, so a sweep file from before a key existed keeps its hash and its directory resumes.
"""

from __future__ import annotations

import hashlib
import json
import math

from segwalk_mjx.control.params import PHYSICAL_PARAM_NAMES, TERRAIN_SHAPE_PARAM_NAMES, ControllerParams
from segwalk_mjx.model.builder import PhysicsConfig
from segwalk_mjx.sweep.schema import SCHEMA_VERSION


def sweep_hash(resolved: dict) -> str:
    text = json.dumps(
        {"schema": SCHEMA_VERSION, **_without_later_defaults(resolved)}, sort_keys=True, separators=(",", ":")
    )
    return hashlib.sha256(text.encode()).hexdigest()


def _without_later_defaults(resolved: dict) -> dict:
    """``resolved`` less the keys added to the schema later that hold their defaults, so that a
    sweep made before a key existed keeps its hash (and its results directory stays resumable)."""
    shapes = {name: getattr(ControllerParams(), name) for name in TERRAIN_SHAPE_PARAM_NAMES}
    later = {
        "terrain": {"params": {}},
        "params": {**physical_defaults(resolved), **shapes},
        "physics": {"contact_cap": 0, "flex_armature": PhysicsConfig().flex_armature},
        "sweep": {"random_offset": 0},
    }
    out = dict(resolved)
    for section, defaults in later.items():
        if section in out:
            out[section] = {
                k: v for k, v in out[section].items() if k not in defaults or not is_default(v, defaults[k])
            }
    return out


def is_default(value, default) -> bool:
    """Whether a sweep's ``value`` is the model's ``default``. Floats within 1e-12 of each other
    count as equal: a derived default (``dims.DEFAULT_FLEX_STIFFNESS``, by bisection through libm's
    sin and cos) can differ in its last bit between hosts, and a results directory made on a GPU
    host must keep its hash, and its physics path, on a workstation."""
    if isinstance(value, float) and isinstance(default, float):
        return math.isclose(value, default, rel_tol=1e-12, abs_tol=0.0)
    return value == default


def physical_defaults(resolved: dict) -> dict[str, float]:
    """Default value of each physical parameter in a sweep (foot friction: ``physics.friction``)."""
    defaults = {name: getattr(ControllerParams(), name) for name in PHYSICAL_PARAM_NAMES}
    defaults["foot_friction"] = resolved.get("physics", {}).get("friction", defaults["foot_friction"])
    return defaults

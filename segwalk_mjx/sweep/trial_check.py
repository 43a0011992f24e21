"""The last check of a sweep: ``validate`` on the controller parameters of its trials.

The schema (:mod:`segwalk_mjx.sweep.schema`) checks each field on its own; only the planned sweep
knows which values meet in one trial (a grid combination, a terrain's value, a random draw), so
the bounds of one parameter relative to another are checked here, once the cases exist.
"""

from __future__ import annotations

import itertools
import re
from typing import TYPE_CHECKING

import numpy as np

from segwalk_mjx.control.params import PARAM_NAMES, ControllerParams, validate
from segwalk_mjx.errors import ParameterError
from segwalk_mjx.sweep.schema import _PARAM_RANGES

if TYPE_CHECKING:  # config imports this module
    from segwalk_mjx.sweep.config import Sweep

# Above this many trials, uniform parameters are checked on their ranges, not on every draw
# (a draw costs ~20 us in Python; the range check is exact for the pairwise bounds of params).
MAX_TRIALS_DRAW_CHECK = 100_000

_VALIDATE_MSG = re.compile(r"^(?P<name>\w+)=(?P<value>\S+)(?: \(trial (?P<trial>\d+)\))?(?P<rest>.*)$")


def check_trials(sweep: Sweep, errors: list[str]):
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
            values = sweep.fixed_params(ids)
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

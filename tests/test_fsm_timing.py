"""``scripts/fsm_timing.py``, the numbers behind docs/CONTROLLER.md's head-delay table, on a yaw
code sequence whose state durations are known."""

import importlib.util
from pathlib import Path

import numpy as np

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "fsm_timing.py"


def _load():
    spec = importlib.util.spec_from_file_location("fsm_timing", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_state_durations_of_a_known_cycle():
    fsm_timing = _load()
    dt = 0.04
    # SYNC 3, WAIT_RISE 5, SWING 7, WAIT_FALL 2 samples per half-cycle, both directions (codes 0-3, 4-7).
    half = [0] * 3 + [1] * 5 + [2] * 7 + [3] * 2
    code = np.array((half + [c + 4 for c in half]) * 4, dtype=np.int32)
    time = dt * (1 + np.arange(code.size))
    got = fsm_timing.state_durations(code, time, start=0.0)
    # The run still going when the record ends (it may be cut short) is left out.
    expected = {0: 3 * dt, 1: 5 * dt, 2: 7 * dt, 3: 2 * dt}
    assert got.keys() == expected.keys()
    for state, duration in expected.items():
        assert abs(got[state] - duration) < 1e-9, (state, got[state])
    # From the start of the last whole cycle: only runs that start there count.
    last_cycle = fsm_timing.state_durations(code, time, start=time[code.size - 2 * len(half)])
    assert last_cycle.keys() == expected.keys() and abs(last_cycle[2] - 7 * dt) < 1e-9
    assert fsm_timing.state_durations(code, time, start=time[-3]) == {}  # only the cut-off run is left

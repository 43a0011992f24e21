"""With overlap the runner keeps the device busy: the next chunk is launched before the host
collects the current one, and at most ``CHUNKS_ON_DEVICE`` chunks are in flight per device."""

import numpy as np
import pytest

from segwalk_mjx.sweep import runner
from segwalk_mjx.sweep.chunk_plan import CHUNKS_ON_DEVICE
from segwalk_mjx.sweep.config import sweep_from_dict
from segwalk_mjx.sweep.store import ResultsDir

SWEEP = {
    "sweep": {"name": "queue", "trials": 8, "chunk_size": 2, "duration_s": 1.0},
    "robot": {"segments": [3]},
    "terrain": {"kinds": ["flat"]},
    "metrics": {"calibration_trials": 2, "transient_s": 0.5},
}


def _events(tmp_path, monkeypatch, overlap: bool) -> list[tuple[str, int]]:
    sweep = sweep_from_dict(SWEEP)
    run = runner._Run(sweep, ResultsDir(tmp_path), {"sessions": [{}]}, nan_trial_ids=(), progress=False, log=print)
    run.overlap = overlap
    events: list[tuple[str, int]] = []
    monkeypatch.setattr(runner, "group_simulator", lambda *a: None)
    run.load_phaser = lambda c: run.phasers.setdefault(c, object()) is not None  # every Phaser saved
    run.launch = lambda sim, ids, device: events.append(("launch", int(ids[0]))) or int(ids[0])
    run.collect = lambda sim, launched, real: events.append(("collect", launched)) or {}
    run.finish_chunk = lambda chunk, obs, t0: events.append(("finish", int(chunk.trial_ids[0])))
    chunks = sweep.chunks()
    run.run_group((3, 1.0), chunks)
    run.drain()
    assert [e for e in events if e[0] == "finish"] == [("finish", int(c.trial_ids[0])) for c in chunks]
    return [e for e in events if e[0] != "finish"]


@pytest.mark.parametrize("overlap", [False, True], ids=["inline", "overlap"])
def test_chunks_in_flight(tmp_path, monkeypatch, overlap):
    events = _events(tmp_path, monkeypatch, overlap)
    ahead = CHUNKS_ON_DEVICE if overlap else 1
    in_flight = np.cumsum([1 if kind == "launch" else -1 for kind, _ in events])
    assert in_flight.max() == ahead and in_flight[-1] == 0
    # Chunks come back in launch order, each launched before the previous one is collected (overlap).
    assert [t for kind, t in events if kind == "collect"] == [0, 2, 4, 6]
    assert events[:2] == ([("launch", 0), ("launch", 2)] if overlap else [("launch", 0), ("collect", 0)])

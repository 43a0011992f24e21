"""scripts/table_readings.py pace: the device's pace read from a committed results directory's
ledger (the numbers docs/BENCHMARKS.md quotes for the hexapod at contact cap 12, one H200)."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("table_readings", ROOT / "scripts" / "table_readings.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_pace_reads_each_chunk_and_the_session_from_the_ledger():
    chunks, sessions = _script().pace(str(ROOT / "docs" / "results" / "paper_3seg_cap12_gpu"))
    by_chunk = chunks.set_index("chunk")
    # Hill (55 s) and stairs (70 s): 1,000 trials at 2 ms steps.
    assert by_chunk.loc[3, "env_steps"] == 27_500_000 and by_chunk.loc[4, "env_steps"] == 35_000_000
    assert abs(by_chunk.loc[3, "gap_s"] - 94.0) < 0.1 and abs(by_chunk.loc[4, "gap_s"] - 119.8) < 0.1
    assert 290_000 < by_chunk.loc[4, "env_steps_per_s"] < 295_000
    # Chunks 1 and 2 came back together: no rate for the second.
    assert by_chunk.loc[2, "gap_s"] < 1 and by_chunk[["env_steps_per_s"]].loc[2].isna().all()
    assert sessions.loc[0, "env_steps"] == 92_500_000 and abs(sessions.loc[0, "wall_s"] - 363.363) < 1e-3


def test_paired_matches_trials_by_their_random_ids_across_offsets():
    # The cap-12 sweep's trial i is paper_gpu's trial 5000 + i (random_offset = 5000): the same
    # hexapod trial, so floating ground, which the cap barely touches, pairs at a ratio of 1.
    ratios = _script().paired(
        str(ROOT / "docs" / "results" / "paper_gpu"), str(ROOT / "docs" / "results" / "paper_3seg_cap12_gpu")
    )
    assert set(ratios.index.get_level_values("n_segments")) == {3}
    assert ratios["trials"].sum() == 5000
    floating = ratios.xs("floating", level="terrain")["median_speed_ratio"]
    assert (abs(floating - 1) < 1e-3).all()

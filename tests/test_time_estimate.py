"""validate's time estimate from benchmark rows: batch dependence and robot-length scaling,
checked against rows drawn from known step-time curves."""

import re

import pytest

from segwalk_mjx.sweep.config import sweep_from_dict
from segwalk_mjx.sweep.cost import EngineRate, _rate_for, estimate, load_rates, time_estimates

LATENCY_S, PER_TRIAL_S = 2.0e-3, 1.2e-6  # a GPU-like step time: latency floor + cost per trial


def gpu_row(n: int, batch: int, per_trial: float = PER_TRIAL_S) -> EngineRate:
    step_s = LATENCY_S + per_trial * batch  # seconds per batched physics step
    return EngineRate("gpu", "card", None, n, batch, batch / step_s, 30.0, 1.5e6, 1.0, f"rec_{n}_{batch}")


def true_rate(batch: int, per_trial: float = PER_TRIAL_S) -> float:
    return batch / (LATENCY_S + per_trial * batch)


def test_step_time_is_interpolated_and_extrapolated_on_an_affine_curve():
    rows = [gpu_row(3, b) for b in (1024, 4096, 8192)]
    for batch in (1000, 256, 2000, 6000):  # below, far below, between the rows
        rate, _, how = _rate_for(rows, 3, batch)
        assert rate == pytest.approx(true_rate(batch), rel=1e-9), batch
        assert ("extrapolated below batch 1024" if batch < 1024 else "interpolated between batches") in how
    rate, row, how = _rate_for(rows, 3, 4096)
    assert rate == pytest.approx(true_rate(4096)) and how == "" and row.batch == 4096
    # Above the largest batch the rate is held, not extrapolated.
    assert _rate_for(rows, 3, 20000)[0] == pytest.approx(true_rate(8192))


def test_extrapolation_never_beats_perfect_scaling():
    # A steep curve (step time that grows fast with batch, as on a loaded CPU) extends to a
    # negative time below its first row; the estimate is floored at perfect scaling instead.
    rows = [EngineRate("cpu", "cpu", 2, 3, b, r, 10.0, None, 1.0, "cpu") for b, r in ((8, 3928.0), (32, 2192.0))]
    rate, _, _ = _rate_for(rows, 3, 2)
    assert rate == pytest.approx(3928.0)  # the batch-8 rate: one step costs at least 2/8 of batch 8's


def test_a_length_with_one_batch_borrows_the_batch_curve_of_another():
    # 8 segments benchmarked at 4096 only; 3 segments at three batches. Below 4096 the 8-segment
    # rate follows the 3-segment curve's shape, far closer than proportional slow-down.
    rows = [gpu_row(3, b) for b in (1024, 4096, 8192)] + [gpu_row(8, 4096, per_trial=4 * PER_TRIAL_S)]
    rate, row, how = _rate_for(rows, 8, 1000)
    shape = true_rate(1000) / true_rate(4096)
    assert rate == pytest.approx(gpu_row(8, 4096, 4 * PER_TRIAL_S).steps_per_s * shape, rel=1e-9)
    assert "batch curve of the 3-segment rows" in how and row.n_segments == 8
    assert rate > gpu_row(8, 4096, 4 * PER_TRIAL_S).steps_per_s * 1000 / 4096  # better than the old bound


def test_one_row_alone_keeps_the_upper_bound():
    rows = [gpu_row(3, 8192)]
    rate, _, how = _rate_for(rows, 3, 1024)
    assert rate == pytest.approx(true_rate(8192) * 1024 / 8192)
    assert "scaled down from batch 8192: an upper bound on time" in how
    # Another length from one row: proportional to length, with the same batch rule.
    rate8, _, how8 = _rate_for(rows, 8, 1024)
    assert rate8 == pytest.approx(rate * 3 / 8) and "scaled from 3 segments" in how8


def test_memory_of_an_unbenchmarked_length_comes_from_the_chunk_planner():
    from segwalk_mjx.sweep.chunk_plan import bytes_per_trial

    sweep = sweep_from_dict(
        {"sweep": {"trials": 10, "chunk_size": 10}, "robot": {"segments": [8]}, "terrain": {"kinds": ["flat"]}}
    )
    cost = estimate(sweep)
    (est,) = time_estimates(sweep, cost, "gpu", [gpu_row(3, b) for b in (1024, 4096)])
    group = cost.groups[0]
    assert est.bytes_per_chunk == pytest.approx(10 * bytes_per_trial(8, group.samples_per_trial)[0])


def test_shipped_gpu_records_describe_one_card_and_give_a_curve():
    gpu = [r for r in load_rates() if r.platform == "gpu"]
    assert gpu, "docs/bench/ has no GPU record"
    assert len({r.device for r in gpu}) == 1, "validate would mix cards"
    assert len({r.batch for r in gpu if r.n_segments == 3}) >= 2, "no batch curve for 3 segments"


def test_rows_of_the_sweeps_own_physics_are_used_and_other_physics_are_named():
    import dataclasses

    from segwalk_mjx.sweep.cost import speed_physics

    base = {"sweep": {"trials": 1000, "chunk_size": 1000}, "robot": {"segments": [3, 8]}}
    base["terrain"] = {"kinds": ["flat"]}
    sweep = sweep_from_dict({**base, "physics": {"contact_cap": {"8": 32}}})
    shipped = [gpu_row(n, b) for n in (3, 8) for b in (1024, 4096)]
    capped = [
        dataclasses.replace(gpu_row(8, b, per_trial=PER_TRIAL_S / 2), physics=speed_physics({"contact_cap": 32}))
        for b in (1024, 4096)
    ]
    (est,) = time_estimates(sweep, estimate(sweep), "gpu", shipped + capped)
    (est_shipped,) = time_estimates(sweep, estimate(sweep), "gpu", shipped)
    # The capped 8-segment rows are the faster: the estimate with them is the shorter, and says nothing.
    assert est.seconds < est_shipped.seconds
    assert "not" not in est.detail.split("8 seg")[1].split(";")[0]
    # Without them the 8-segment rate is the shipped rows', and the estimate says whose physics it is.
    said = r"8 seg [^;]*, benchmarked with the shipped physics, not this sweep's contact_cap 32\)"
    assert re.search(said, est_shipped.detail)
    # The uncapped hexapod is benchmarked at its own (shipped) physics either way.
    assert "not" not in est_shipped.detail.split("3 seg")[1].split(";")[0]

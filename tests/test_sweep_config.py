"""Sweep files: schema, validation messages, enumeration, random draws and chunk layout (no simulation)."""

from pathlib import Path

import numpy as np
import pytest

from segwalk_mjx.control.params import PARAM_NAMES, ControllerParams
from segwalk_mjx.sweep.config import SweepError, UserError, load_sweep, sweep_from_dict

SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"


def make(data=None, **kw):
    base = {"sweep": {"name": "t", "trials": 3, "chunk_size": 4, "duration_s": 4.0}, "terrain": {"kinds": ["flat"]}}
    for section, values in (data or {}).items():
        base.setdefault(section, {}).update(values)
    return sweep_from_dict(base, **kw)


def errors_of(data=None, **kw) -> list[str]:
    with pytest.raises(SweepError) as info:
        make(data, **kw)
    return info.value.messages


@pytest.mark.parametrize("path", sorted(SWEEPS.glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_sweeps_validate(path):
    name = path.stem
    sweep = load_sweep(path)
    assert sweep.name == name
    assert sweep.n_trials == len(sweep.cases) * sweep.trials
    ids = np.concatenate([c.trial_ids for c in sweep.chunks()])
    assert np.array_equal(np.sort(ids), np.arange(sweep.n_trials))
    if name == "table1":
        assert sweep.n_trials <= 110_000
    if name == "paper":
        # the 8-segment robot first (the sweep file says why)
        assert sweep.segments == [8, 3] and len(sweep.terrains) == 5 and sweep.trials == 1000
        # whole traversals: hill and stairs run longer; no chunk is padded
        assert {c.terrain: c.duration_s for c in sweep.cases} == {
            "floating": 20.0,
            "flat": 20.0,
            "rough": 20.0,
            "hill": 55.0,
            "stairs": 70.0,
        }
        assert all(len(c.trial_ids) == sweep.chunk_size for c in sweep.chunks())
    if name == "quick":
        assert sweep.segments == [3] and sweep.terrains == ["flat", "rough"] and sweep.trials == 8


def test_defaults_and_param_forms():
    sweep = make(
        {
            "params": {
                "psi_max": 0.5,
                "psi_thres": [0.1, 0.2],
                "delta_phi": {"range": [0.2, 0.8], "n": 3},
                "t_rise": {"uniform": [0.05, 0.2]},
            }
        }
    )
    assert [c.grid for c in sweep.cases[:3]] == [
        {"psi_thres": 0.1, "delta_phi": 0.2},
        {"psi_thres": 0.1, "delta_phi": 0.5},
        {"psi_thres": 0.1, "delta_phi": 0.8},
    ]
    assert len(sweep.cases) == 6 and sweep.n_trials == 18
    values = sweep.trial_params(np.arange(sweep.n_trials))
    assert set(values) == set(PARAM_NAMES)
    assert np.all(values["psi_max"] == 0.5)
    assert np.all(values["phi_up"] == ControllerParams().phi_up)  # unnamed fields keep defaults
    assert np.all((values["t_rise"] >= 0.05) & (values["t_rise"] < 0.2))
    assert len(np.unique(values["t_rise"])) == 18
    # trial_id = case_id * trials + k
    assert np.array_equal(sweep.case_of(np.arange(18)), np.repeat(np.arange(6), 3))


def test_random_draws_depend_only_on_seed_and_trial_id():
    a = make({"params": {"t_fall": {"uniform": [0.0, 0.3]}}, "sweep": {"seed": 5, "trials": 10}})
    b = make({"params": {"t_fall": {"uniform": [0.0, 0.3]}}, "sweep": {"seed": 5, "trials": 10, "chunk_size": 3}})
    ids = np.array([7, 2, 9])
    assert np.array_equal(a.trial_params(ids)["t_fall"], b.trial_params(ids)["t_fall"])
    assert np.array_equal(a.trial_params(ids)["t_fall"], a.trial_params(np.arange(10))["t_fall"][ids])
    expected = np.random.default_rng([5, 7]).uniform(0.0, 0.3)
    assert a.trial_params([7])["t_fall"][0] == expected
    c = make({"params": {"t_fall": {"uniform": [0.0, 0.3]}}, "sweep": {"seed": 6, "trials": 10}})
    assert not np.array_equal(a.trial_params(ids)["t_fall"], c.trial_params(ids)["t_fall"])


def test_enumeration_order_and_hash():
    s = make({"robot": {"segments": [3, 8]}, "terrain": {"kinds": ["flat", "rough"]}, "params": {"t_fall": [0.1, 0.2]}})
    assert [(c.n_segments, c.terrain, c.grid["t_fall"]) for c in s.cases] == [
        (3, "flat", 0.1),
        (3, "flat", 0.2),
        (3, "rough", 0.1),
        (3, "rough", 0.2),
        (8, "flat", 0.1),
        (8, "flat", 0.2),
        (8, "rough", 0.1),
        (8, "rough", 0.2),
    ]
    again = sweep_from_dict(s.resolved)
    assert again.hash == s.hash  # the resolved sweep round-trips (resume relies on it)
    assert make(trials=5).hash != make().hash
    assert make(chunk_size=7).hash != make().hash
    assert make(trials=5).trials == 5


@pytest.mark.parametrize("trials,m,cs", [(8, 5, 4), (8, 5, 7), (6, 8, 4), (10, 3, 3), (3, 8, 16), (20, 8, 8)])
def test_chunk_layout(trials, m, cs):
    s = make(
        {
            "sweep": {"trials": trials, "chunk_size": cs},
            "terrain": {"kinds": ["flat", "rough"]},
            "robot": {"segments": [3, 4]},
            "metrics": {"calibration_trials": m},
        }
    )
    chunks = s.chunks()
    ids = np.concatenate([c.trial_ids for c in chunks])
    assert np.array_equal(np.sort(ids), np.arange(s.n_trials))  # every trial exactly once
    assert all(1 <= len(c.trial_ids) <= cs for c in chunks)
    assert [c.chunk_id for c in chunks] == list(range(len(chunks)))
    for c in chunks:
        assert len(set(s.trial_table(c.trial_ids)["n_segments"])) == 1  # one compiled shape per chunk
        assert len(c.padded(cs)) == cs
    mm = min(m, trials)
    position = {int(t): i for i, c in enumerate(chunks) for t in c.trial_ids}
    for case in s.cases:
        block = [position[int(t)] for t in s.calibration_ids(case)]
        rest = [position[int(t)] for t in case.trial_ids[mm:]]
        if mm <= cs:
            assert len(set(block)) == 1  # a block that fits never straddles chunks
        if rest:
            assert min(rest) >= max(block)  # calibration is simulated no later than the rest


def test_per_terrain_durations_group_chunks():
    s = make(
        {
            "sweep": {"trials": 3, "chunk_size": 8},
            "terrain": {"kinds": ["flat", "hill", "stairs"], "duration_s": {"hill": 6.0, "stairs": 6.0}},
        }
    )
    assert [c.duration_s for c in s.cases] == [4.0, 6.0, 6.0]
    assert s.group_keys() == [(3, 4.0), (3, 6.0)]
    for c in s.chunks():
        assert {s.cases[k].duration_s for k in s.case_of(c.trial_ids)} == {c.duration_s}  # one length per chunk
    assert s.sim_config(3, 6.0).duration == 6.0 and s.sim_config(3).duration == 4.0
    assert s.env_steps() == 8 * 2000 + 8 * 3000  # a chunk of 4 s and one of 6 s, each padded to 8 trials
    messages = errors_of({"terrain": {"duration_s": {"hill": 0.0, "lava": 5.0}}})
    assert any("terrain.duration_s.hill=0 outside allowed range (0, 3600] s" in m for m in messages)
    assert any("'lava' is not a terrain" in m for m in messages)
    assert any("must be a table" in m for m in errors_of({"terrain": {"duration_s": 5.0}}))


def test_per_terrain_params_override_fixed_values_only_there():
    s = make(
        {
            "terrain": {"kinds": ["flat", "hill"], "params": {"hill": {"t_rise": 0.3, "t_fall": 0.5}}},
            "params": {"psi_max": [0.58, 0.6]},
        }
    )
    rows = s.trial_params(np.concatenate([c.trial_ids for c in s.cases]))
    terrain = np.repeat([c.terrain for c in s.cases], s.trials)
    assert set(rows["t_rise"][terrain == "hill"]) == {0.3} and set(rows["t_fall"][terrain == "hill"]) == {0.5}
    assert set(rows["t_rise"][terrain == "flat"]) == {ControllerParams().t_rise}
    assert set(rows["psi_max"][terrain == "hill"]) == {0.58, 0.6}  # grid axes untouched
    assert "t_rise=0.3" in s.cases[2].describe()
    # a sweep without the key keeps its hash; with it, the hash changes
    plain = {"terrain": {"kinds": ["flat", "hill"]}}
    assert make(plain).hash == make({"terrain": {"kinds": ["flat", "hill"], "params": {}}}).hash
    assert make(plain).hash != make({"terrain": {"kinds": ["flat", "hill"], "params": {"hill": {"t_rise": 0.3}}}}).hash


@pytest.mark.parametrize(
    "params, message",
    [
        ({"hill": {"t_rise": -1.0}}, "terrain.params.hill.t_rise=-1 outside allowed range [0, 10] s"),
        ({"stairs": {"t_rise": 0.3}}, "terrain.params.stairs: 'stairs' is not in terrain.kinds"),
        ({"hill": {"speed": 1.0}}, "unknown key terrain.params.hill.speed"),
        ({"hill": 3.0}, "must be a table of terrain -> {parameter = number}"),
        ({"hill": {"psi_max": 0.5}}, "params.psi_max=[0.58, 0.6] is a grid axis or drawn per trial"),
    ],
)
def test_per_terrain_params_errors_name_the_field(params, message):
    messages = errors_of({"terrain": {"kinds": ["flat", "hill"], "params": params}, "params": {"psi_max": [0.58, 0.6]}})
    assert any(message in m for m in messages), messages


def test_summary_mentions_counts():
    text = make({"params": {"t_fall": [0.1, 0.2]}}).summary()
    assert "cases 2" in text and "total trials 6" in text and "chunks" in text


# ---- errors ---------------------------------------------------------------------------------------
def test_unknown_section_and_key():
    msgs = errors_of({"sweeep": {"x": 1}, "sweep": {"trails": 3}, "params": {"psi_maxx": 0.3}})
    text = "\n".join(msgs)
    assert "unknown section [sweeep]" in text
    assert "unknown key sweep.trails" in text and "trials" in text
    assert "unknown key params.psi_maxx" in text and "psi_max" in text
    assert len(msgs) == 3


def test_wrong_types_are_all_reported():
    msgs = errors_of(
        {
            "sweep": {"trials": "many", "seed": 1.5, "duration_s": True},
            "physics": {"iterations": 2.5, "solver": 3},
            "terrain": {"kinds": "flat"},
            "params": {"psi_max": "big"},
        }
    )
    for field in (
        "sweep.trials",
        "sweep.seed",
        "sweep.duration_s",
        "physics.iterations",
        "physics.solver",
        "terrain.kinds",
        "params.psi_max",
    ):
        assert any(m.startswith(field) for m in msgs), (field, msgs)
    assert all("\n" not in m for m in msgs)


@pytest.mark.parametrize(
    "data,field,allowed",
    [
        ({"sweep": {"trials": 0}}, "sweep.trials", ">= 1"),
        ({"sweep": {"chunk_size": 0}}, "sweep.chunk_size", ">= 1"),
        ({"sweep": {"duration_s": 4000.0}}, "sweep.duration_s", "(0, 3600]"),
        ({"sweep": {"duration_s": 0.0}}, "sweep.duration_s", "(0, 3600]"),
        ({"sweep": {"seed": -1}}, "sweep.seed", "[0, "),
        ({"sweep": {"random_offset": -1}}, "sweep.random_offset", "[0, 2147483647]"),
        ({"sweep": {"random_offset": 2**31}}, "sweep.random_offset", "[0, 2147483647]"),
        ({"robot": {"segments": [3, 40]}}, "robot.segments", "[2, 32]"),
        ({"robot": {"segments": 1}}, "robot.segments", "[2, 32]"),
        ({"terrain": {"kinds": ["flat", "lava"]}}, "terrain.kinds", "floating, flat, rough, hill, stairs"),
        ({"physics": {"timestep": 0.1}}, "physics.timestep", "[1e-4, 0.01]"),
        ({"physics": {"solver": "pgs"}}, "physics.solver", "newton"),
        ({"physics": {"friction": -1.0}}, "physics.friction", "[0, 5]"),
        ({"physics": {"flex_armature": 0.1}}, "physics.flex_armature", "[1e-5, 1e-2] kg m^2"),
        ({"sim": {"obs_every": 5, "control_decimation": 2}}, "sim.obs_every", "multiple"),
        ({"params": {"psi_max": 0.7}}, "params.psi_max", "(0, 0.6]"),
        ({"params": {"delta_phi": {"range": [0.0, 1.5], "n": 3}}}, "params.delta_phi", "[0, 1.0]"),
        ({"params": {"t_rise": {"uniform": [-1.0, 0.2]}}}, "params.t_rise", "[0, 10]"),
        ({"params": {"psi_thres": 0.59, "psi_max": 0.5}}, "params.psi_thres", "(-psi_max, psi_max)"),
        ({"params": {"phi_up_thres": -0.05}}, "params.phi_up_thres", "[-1.0, phi_up)"),
        ({"params": {"t_fall": {"range": [0.3, 0.1], "n": 2}}}, "params.t_fall", "lo >= hi"),
        ({"params": {"t_fall": {"values": [0.1]}}}, "params.t_fall", "uniform"),
        ({"metrics": {"transient_s": 3.99}}, "metrics.transient_s", "at least 2 samples"),
        ({"output": {"timeseries_trials": -1}}, "output.timeseries_trials", ">= 0"),
    ],
)
def test_out_of_range_values_name_field_value_and_range(data, field, allowed):
    msgs = errors_of(data)
    hits = [m for m in msgs if m.startswith(field)]
    assert hits, msgs
    assert allowed in hits[0], hits[0]


def test_all_errors_collected_at_once():
    msgs = errors_of(
        {
            "sweep": {"trials": 0, "chunk_size": 0, "duration_s": -1.0},
            "robot": {"segments": [1]},
            "terrain": {"kinds": ["moon"]},
            "physics": {"iterations": 0, "timestep": 1.0},
        }
    )
    assert len(msgs) == 7, msgs


def test_relative_constraint_reports_trial_and_case():
    msgs = errors_of({"params": {"psi_max": [0.3, 0.6], "psi_thres": 0.5}})
    assert len(msgs) == 1
    assert msgs[0].startswith("params.psi_thres=0.5 (trial_id 0, case 0: segments=3, terrain=flat, psi_max=0.3)")
    assert "drop_invalid_cases" in msgs[0]


def test_drop_invalid_cases():
    s = make({"sweep": {"drop_invalid_cases": True}, "params": {"psi_max": [0.3, 0.6], "psi_thres": [0.2, 0.5]}})
    assert [c.grid for c in s.cases] == [
        {"psi_max": 0.3, "psi_thres": 0.2},
        {"psi_max": 0.6, "psi_thres": 0.2},
        {"psi_max": 0.6, "psi_thres": 0.5},
    ]
    assert s.dropped_cases == 1


def test_trials_override_is_validated():
    msgs = errors_of(trials=0)
    assert msgs[0].startswith("sweep.trials (--trials)=0") or msgs[0].startswith("sweep.trials=0"), msgs


def test_bad_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[sweep\nname = 1\n")
    with pytest.raises(SweepError) as info:
        load_sweep(bad)
    assert "invalid TOML" in info.value.messages[0]
    with pytest.raises(UserError) as info:
        load_sweep(tmp_path / "missing.toml")
    assert "cannot read sweep file" in info.value.messages[0]


# ---- size: lazy counts, bounded validation -------------------------------------------------------
@pytest.mark.parametrize("segments", [[3], [3, 4]])
@pytest.mark.parametrize("terrains", [["flat"], ["flat", "rough", "hill"]])
def test_chunk_count_matches_the_layout(segments, terrains):
    """Sweep.n_chunks() counts what chunks() builds, without building it."""
    from segwalk_mjx.sweep.config import _group_chunk_count, _group_layout

    for trials in (1, 2, 5, 8, 13):
        for m in (1, 3, 5, 8):
            for cs in (1, 2, 3, 4, 5, 7, 8, 16, 50):
                s = make(
                    {
                        "sweep": {"trials": trials, "chunk_size": cs},
                        "robot": {"segments": segments},
                        "terrain": {"kinds": terrains},
                        "metrics": {"calibration_trials": m},
                    }
                )
                counted = s.n_chunks()
                assert counted == len(s.chunks()), (trials, m, cs)
                assert s.chunk_counts() == {n: sum(c.n_segments == n for c in s.chunks()) for n in s.groups()}
                mm = min(m, trials)
                for n in s.groups():
                    cases = [c for c in s.cases if c.n_segments == n]
                    assert _group_chunk_count(cases, mm, cs) == len(_group_layout(cases, mm, cs))


def test_validate_of_the_largest_sweep_stays_small():
    """10^8 trials (the cap) validate in seconds and a few MB (was 11 GB and a MemoryError)."""
    import time
    import tracemalloc

    from segwalk_mjx.sweep import cost
    from segwalk_mjx.sweep.config import MAX_TRIALS_TOTAL

    data = {
        "sweep": {"trials": MAX_TRIALS_TOTAL // 2, "chunk_size": 256},
        "terrain": {"kinds": ["flat", "rough"]},
        "params": {"t_fall": {"uniform": [0.05, 0.2]}, "psi_thres": {"uniform": [0.3, 0.5]}},
    }
    tracemalloc.start()
    t = time.time()
    try:
        s = make(data)
        text = s.summary()
        lines, warnings = cost.report(s)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert time.time() - t < 20
    assert peak < 50e6, peak
    assert s.n_trials == MAX_TRIALS_TOTAL and f"total trials {MAX_TRIALS_TOTAL}" in text
    assert f"chunks {-(-MAX_TRIALS_TOTAL // 256)}" in text  # no calibration gaps: chunks are full
    assert any("years" in w or "days" in w for w in warnings), warnings
    assert any("files" in w for w in warnings), warnings


def test_large_sweeps_check_uniform_ranges_at_their_ends():
    from segwalk_mjx.sweep.trial_check import MAX_TRIALS_DRAW_CHECK

    big = {"sweep": {"trials": MAX_TRIALS_DRAW_CHECK + 1}}
    ok = make({**big, "params": {"psi_max": 0.6, "psi_thres": {"uniform": [0.3, 0.6]}}})  # draws are < 0.6
    assert ok.n_trials == MAX_TRIALS_DRAW_CHECK + 1
    msgs = errors_of({**big, "params": {"psi_max": [0.4, 0.6], "psi_thres": {"uniform": [0.3, 0.5]}}})
    assert len(msgs) == 1, msgs
    assert msgs[0].startswith("params.psi_thres=0.5 (case 0: segments=3, terrain=flat, psi_max=0.4, a uniform")
    assert "(-psi_max, psi_max)" in msgs[0] and "drop_invalid_cases" in msgs[0]
    # Small sweeps still check the actual draws, trial by trial.
    msgs = errors_of({"sweep": {"trials": 50}, "params": {"psi_max": 0.4, "psi_thres": {"uniform": [0.3, 0.5]}}})
    assert msgs[0].startswith("params.psi_thres=") and "(trial_id " in msgs[0]


def test_too_many_cases_is_an_error():
    from segwalk_mjx.sweep.config import MAX_CASES

    msgs = errors_of(
        {
            "sweep": {"trials": 1},
            "params": {"t_rise": {"range": [0.0, 1.0], "n": 1000}, "t_fall": {"range": [0.0, 1.0], "n": 101}},
        }
    )
    assert len(msgs) == 1 and f"more than the allowed {MAX_CASES}" in msgs[0]
    assert "1000 t_rise" in msgs[0] and "101 t_fall" in msgs[0]


def test_sweep_file_not_utf8(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_bytes(b'[sweep]\nname = "\xff"\n')
    with pytest.raises(UserError) as info:
        load_sweep(path)
    assert "is not UTF-8 text (byte 0xff at offset 16)" in info.value.messages[0]


def test_terrain_shape_parameters_are_swept_and_checked():
    sweep = sweep_from_dict(
        {"terrain": {"kinds": ["hill", "stairs"]}, "params": {"hill_slope_deg": [8.0, 20.0], "stair_riser": 0.03}}
    )
    assert {c.grid["hill_slope_deg"] for c in sweep.cases} == {8.0, 20.0}
    values = sweep.trial_params(np.arange(sweep.n_trials))
    assert set(values["stair_riser"]) == {0.03}
    messages = errors_of({"params": {"hill_slope_deg": 40.0, "stair_riser": 0.06}})
    assert any("hill_slope_deg" in m and "[0, 35] degrees" in m for m in messages), messages
    assert any("stair_riser" in m and "[0, 0.05] m" in m for m in messages), messages


def test_validate_names_the_chunk_size_that_pads_least():
    from segwalk_mjx.sweep.cost import least_padding_chunk_size, padding_at, report

    # 3 cases x 500 trials at chunk 1000: chunks of 1000 and 500 (padded to 1000): 25% padding.
    sweep = sweep_from_dict(
        {"sweep": {"trials": 500, "chunk_size": 1000}, "terrain": {"kinds": ["floating", "flat", "rough"]}}
    )
    assert padding_at(sweep, 1000) == pytest.approx(0.25) and padding_at(sweep, 750) == 0.0
    assert least_padding_chunk_size(sweep) == (750, 0.0)  # the largest size that pads nothing
    lines, _ = report(sweep, rates=[])
    assert "  padding: 25% of the work; chunk_size = 750 would pad 0%" in lines
    exact = sweep_from_dict({"sweep": {"trials": 500, "chunk_size": 500}, "terrain": {"kinds": ["flat", "rough"]}})
    assert not any("padding:" in line for line in report(exact, rates=[])[0])


def test_flex_armature_builds_the_hinges_and_its_default_keeps_old_hashes():
    """physics.flex_armature reaches the compliant hinges of the model (and only them); a sweep
    that states the shipped value hashes as one from before the key existed (still resumable)."""
    import mujoco

    from segwalk_mjx.model.builder import build_model

    stiff = make({"physics": {"flex_armature": 1e-3}})
    model = build_model(stiff.sim_config(3, stiff.duration_s).robot)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, model.dof_jntid[i]) or "" for i in range(model.nv)]
    flex = np.array(["_flex" in n for n in names])
    assert flex.sum() == 3 * 2 * 2  # 3 segments x 2 legs x 2 hinges
    assert np.allclose(model.dof_armature[flex], 1e-3) and not np.any(np.isclose(model.dof_armature[~flex], 1e-3))
    shipped = make({"physics": {"flex_armature": 1e-4}})
    assert shipped.hash == make().hash and stiff.hash != make().hash


def test_random_offset_makes_a_subset_sweep_draw_the_other_sweeps_trials():
    """A sweep of one of another's cases with random_offset = that case's first trial id draws the
    same parameters and trial keys per trial; offset 0 keeps the hash of a sweep without the key."""
    import jax

    from segwalk_mjx.sim.rollout import trial_keys

    draw = {"t_fall": {"uniform": [0.0, 0.3]}}
    whole = make({"params": draw, "sweep": {"seed": 5, "trials": 4}, "terrain": {"kinds": ["flat", "rough"]}})
    rough = make(
        {"params": draw, "sweep": {"seed": 5, "trials": 4, "random_offset": 4}, "terrain": {"kinds": ["rough"]}}
    )
    ids = np.arange(4)
    assert np.array_equal(rough.random_ids(ids), whole.cases[1].trial_ids)
    assert np.array_equal(rough.trial_params(ids)["t_fall"], whole.trial_params(ids + 4)["t_fall"])
    assert not np.array_equal(rough.trial_params(ids)["t_fall"], whole.trial_params(ids)["t_fall"])
    assert np.array_equal(
        jax.random.key_data(trial_keys(5, rough.random_ids(ids))), jax.random.key_data(trial_keys(5, ids + 4))
    )
    assert make({"sweep": {"random_offset": 0}}).hash == make().hash != make({"sweep": {"random_offset": 4}}).hash


def test_a_derived_default_one_bit_off_is_still_the_default():
    """The hexapod's hinge stiffness is derived by bisection through libm, and GPU hosts get a
    value one bit away from this one: a sweep stating either hashes alike and builds the default
    model; a real change of it does neither."""
    import math

    from segwalk_mjx.model import dims

    one_bit_off = math.nextafter(dims.DEFAULT_FLEX_STIFFNESS, 0.0)
    near = make({"params": {"flex_stiffness": one_bit_off}})
    assert near.hash == make().hash and not near.per_trial_physics
    stiffer = make({"params": {"flex_stiffness": 3.5}})
    assert stiffer.hash != make().hash and stiffer.per_trial_physics


def test_every_committed_results_directory_keeps_its_hash_here():
    """The manifests of docs/results/ (most made on a GPU host) hash to what they recorded, so
    `segwalk resume` and `segwalk trial` accept them on this machine."""
    import json

    from segwalk_mjx.sweep.config import sweep_hash

    manifests = sorted(Path(__file__).resolve().parents[1].glob("docs/results/*/manifest.json"))
    checked = 0
    for path in manifests:
        manifest = json.loads(path.read_text())
        if isinstance(manifest.get("sweep"), dict):
            assert sweep_hash(manifest["sweep"]) == manifest["sweep_hash"], path.parent.name
            checked += 1
    assert checked >= 5

"""physics.contact_cap (MJX's max_contact_points): a cap that never binds leaves the physics as it
was (up to float round-off), a cap that binds is flagged per trial, and a sweep carries both."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from segwalk_mjx.control.params import ControllerParams
from segwalk_mjx.model.builder import PhysicsConfig, RobotConfig, build_model
from segwalk_mjx.sweep.config import SweepError, sweep_from_dict

BASE = {
    "sweep": {"name": "cap", "trials": 2, "chunk_size": 4, "duration_s": 0.4},
    "terrain": {"kinds": ["flat", "rough"]},
    "metrics": {"transient_s": 0.1, "calibration_trials": 2},
}


def _with_physics(**physics):
    return sweep_from_dict({**BASE, "physics": physics})


def test_cap_is_validated_and_a_zero_cap_keeps_the_sweep_hash():
    assert _with_physics(contact_cap=0).hash == sweep_from_dict(BASE).hash
    assert _with_physics(contact_cap=12).hash != sweep_from_dict(BASE).hash
    for bad in (-1, 10_001):
        with pytest.raises(SweepError, match=r"physics.contact_cap=.* must be an integer in \[0, 10000\]"):
            _with_physics(contact_cap=bad)


def test_bench_rejects_a_bad_cap_before_compiling(capsys):
    from segwalk_mjx import cli

    assert cli.main(["bench", "--quick", "--contact-cap", "-1"]) == 2
    assert "bench: physics.contact_cap=-1 must be an integer in [0, 10000]" in capsys.readouterr().err


def test_cap_reaches_the_mjx_model_and_not_cpu_mujoco_physics():
    import mujoco

    capped = build_model(RobotConfig(n_segments=3, physics=PhysicsConfig(contact_cap=12)))
    assert capped.nnumeric == 1 and mujoco.mj_id2name(capped, mujoco.mjtObj.mjOBJ_NUMERIC, 0) == "max_contact_points"
    assert capped.numeric_data[0] == 12
    assert build_model(RobotConfig(n_segments=3)).nnumeric == 0


@pytest.mark.slow  # three compiles of a 3-segment rollout
def test_a_cap_that_never_binds_changes_nothing_and_a_tight_one_is_flagged():
    from segwalk_mjx.sim.config import SimConfig
    from segwalk_mjx.sim.rollout import trial_keys
    from segwalk_mjx.sim.simulator import Simulator
    from segwalk_mjx.terrain.kinds import TERRAIN_CODES

    codes = np.array([TERRAIN_CODES["flat"], TERRAIN_CODES["rough"]], np.int32)
    keys = trial_keys(7, np.arange(2))

    def run(cap):
        cfg = SimConfig(robot=RobotConfig(n_segments=3, physics=PhysicsConfig(contact_cap=cap)), duration=1.0)
        return Simulator(cfg, batch_block=2).rollout(keys, ControllerParams(), codes)

    free, loose, tight = run(0), run(24), run(4)
    assert "contact_cap_hit" not in free
    # 6 feet and 6 belly spheres give 48 candidates; a standing hexapod touches with far fewer
    # than 24, so the dropped ones are all apart from the ground: only the summation order moves.
    assert not loose["contact_cap_hit"].any()
    np.testing.assert_allclose(loose["seg_pos"], free["seg_pos"], atol=2e-3)
    assert np.array_equal(loose["contact"][:, :10], free["contact"][:, :10])
    # Four contacts cannot hold a robot standing on six feet: every trial is flagged.
    assert tight["contact_cap_hit"].all()


@pytest.mark.slow  # one 3-segment compile and a 0.4 s sweep
def test_a_sweep_with_a_cap_has_the_column_the_count_and_the_report_line(tmp_path):
    from segwalk_mjx.report.report import write_report
    from segwalk_mjx.sweep.engine import run_sweep

    out = tmp_path / "cap"
    res = run_sweep(_with_physics(contact_cap=4), out, progress=False, log=lambda msg: None)
    table = pd.read_parquet(out / "trials.parquet")
    assert table["contact_cap_hit"].dtype == bool and table["contact_cap_hit"].all()
    assert res["contact_cap_hit"] == 4
    report = write_report(out).read_text()
    assert "| contact cap | 4 contacts per step; 4 trials may have lost a touching contact" in report


def test_a_cap_per_robot_length_builds_each_robot_with_its_own():
    sweep = sweep_from_dict({**BASE, "robot": {"segments": [3, 8]}, "physics": {"contact_cap": {"8": 32}}})
    assert sweep.contact_caps == {3: 0, 8: 32}
    assert sweep.sim_config(8).robot.physics.contact_cap == 32
    assert sweep.sim_config(3).robot.physics.contact_cap == 0
    # The other physics fields are the sweep's for both robots.
    assert sweep.sim_config(3).robot.physics == dataclasses.replace(sweep.sim_config(8).robot.physics, contact_cap=0)
    same_for_all = sweep_from_dict({**BASE, "robot": {"segments": [3, 8]}, "physics": {"contact_cap": 12}})
    assert same_for_all.contact_caps == {3: 12, 8: 12}
    assert sweep.hash != same_for_all.hash != sweep_from_dict({**BASE, "robot": {"segments": [3, 8]}}).hash


@pytest.mark.parametrize(
    "cap, message",
    [
        ({"5": 32}, r"physics.contact_cap: '5' is not a robot length of this sweep; allowed: 3, 8"),
        ({"eight": 32}, r"physics.contact_cap: 'eight' is not a robot length"),
        ({"8": -1}, r"physics.contact_cap=-1 must be an integer in \[0, 10000\].*\(robot length 8\)"),
        ({"8": 3.5}, r"physics.contact_cap=\{\"8\": 3.5\} must be a table of robot length -> integer"),
        ("32", r"physics.contact_cap=\"32\" has type string; expected an integer or a table"),
    ],
)
def test_a_bad_cap_table_names_the_field_and_what_is_allowed(cap, message):
    with pytest.raises(SweepError, match=message):
        sweep_from_dict({**BASE, "robot": {"segments": [3, 8]}, "physics": {"contact_cap": cap}})


def test_the_report_says_the_cap_of_each_length():
    from segwalk_mjx.report.tables import cap_text

    assert cap_text({"8": 32, "3": 12}) == "12 (3 segments), 32 (8 segments); other lengths none"
    assert cap_text(12) == "12"


@pytest.mark.slow  # a 2- and a 3-segment compile and a 0.4 s sweep
def test_a_sweep_with_a_cap_on_one_length_flags_only_that_robot(tmp_path):
    from segwalk_mjx.sweep.engine import run_sweep

    sweep = sweep_from_dict({**BASE, "robot": {"segments": [2, 3]}, "physics": {"contact_cap": {"3": 4}}})
    run_sweep(sweep, tmp_path / "cap", progress=False, log=lambda msg: None)
    table = pd.read_parquet(tmp_path / "cap" / "trials.parquet")
    assert table["contact_cap_hit"].dtype == bool
    # Four contacts cannot hold the hexapod on six feet; the uncapped 2-segment robot has no cap to hit.
    by_length = table.groupby("n_segments")["contact_cap_hit"].agg(["all", "any"])
    assert by_length.loc[3, "all"] and not by_length.loc[2, "any"]

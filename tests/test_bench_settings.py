"""`segwalk bench` solver settings: checked before anything compiles, and carried into every row's
model (the record's settings say what the rows ran with)."""

import argparse

import mujoco

from segwalk_mjx import cli
from segwalk_mjx.bench.__main__ import add_arguments, settings_from
from segwalk_mjx.bench.bench import robot_config
from segwalk_mjx.model.builder import build_model


def _settings(*argv):
    p = argparse.ArgumentParser()
    add_arguments(p)
    return settings_from(p.parse_args(list(argv)))


def test_bench_rejects_a_bad_jacobian_before_compiling(capsys):
    assert cli.main(["bench", "--quick", "--jacobian", "dens"]) == 2
    assert "bench: physics.jacobian='dens' not in ('auto', 'dense', 'sparse')" in capsys.readouterr().err


def test_jacobian_setting_reaches_the_model():
    assert _settings().jacobian == "auto"
    dense = build_model(robot_config(_settings("--jacobian", "dense", "--iterations", "2"), 8))
    assert dense.opt.jacobian == mujoco.mjtJacobian.mjJAC_DENSE and dense.opt.iterations == 2
    assert build_model(robot_config(_settings(), 8)).opt.jacobian == mujoco.mjtJacobian.mjJAC_AUTO


def test_flex_armature_setting_reaches_the_hinges_and_is_checked(capsys):
    model = build_model(robot_config(_settings("--flex-armature", "1e-3"), 3))
    flex = [i for i in range(model.nv) if "_flex" in (model.joint(model.dof_jntid[i]).name or "")]
    assert len(flex) == 12 and all(abs(model.dof_armature[i] - 1e-3) < 1e-12 for i in flex)
    assert _settings().flex_armature is None  # the shipped hinges unless asked
    assert cli.main(["bench", "--quick", "--flex-armature", "1"]) == 2
    assert "physics.flex_armature=1.0 outside [1e-5, 1e-2] kg m^2" in capsys.readouterr().err


def test_bench_refuses_an_existing_end_to_end_directory_before_compiling(tmp_path, capsys):
    assert cli.main(["bench", "--quick", "--end-to-end", "sweeps/quick.toml", "--end-to-end-out", str(tmp_path)]) == 2
    assert f"bench: --end-to-end-out {tmp_path} exists" in capsys.readouterr().err

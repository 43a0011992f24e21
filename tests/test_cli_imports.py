"""`segwalk --help` and `segwalk validate` stay free of JAX and MJX (fast, and nothing touches
JAX before `--device` is applied): each runs in a fresh interpreter that then lists the heavy
modules it imported."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"
HEAVY = ("jax", "jaxlib", "mujoco.mjx")

# Runs the package's __main__ (what `python -m segwalk_mjx.cli` and the console script run),
# then reports its exit code and the heavy modules in sys.modules on the last stderr line.
PROBE = f"""
import json, runpy, sys
code = 0
try:
    runpy.run_module("segwalk_mjx.cli", run_name="__main__", alter_sys=True)
except SystemExit as exc:
    code = exc.code
print("probe:", code, json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)), file=sys.stderr)
"""


def heavy_modules_after(*args) -> tuple[int, list[str], str]:
    res = subprocess.run([sys.executable, "-c", PROBE, *map(str, args)], capture_output=True, text=True, timeout=120)
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("probe: "), res.stderr
    code, _, modules = last.removeprefix("probe: ").partition(" ")
    return int(code), json.loads(modules), res.stdout


@pytest.mark.parametrize(
    "args",
    [
        ["--help"],
        ["run", "--help"],
        ["resume", "--help"],
        ["render", "--help"],
        ["bench", "--help"],
        ["validate", SWEEPS / "quick.toml"],
        ["validate", SWEEPS / "paper.toml", "--trials", "2", "--device", "gpu"],
    ],
    ids=lambda a: " ".join(str(x) for x in a[:2] if "/" not in str(x)) or "validate",
)
def test_help_and_validate_import_neither_jax_nor_mjx(args):
    code, heavy, stdout = heavy_modules_after(*args)
    assert code == 0 and stdout, stdout
    assert heavy == [], f"`segwalk {' '.join(map(str, args))}` imported {heavy}"


def test_validate_of_a_bad_file_stays_light_too(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[sweep]\nname = "x"\ntrials = 0\n')
    code, heavy, _ = heavy_modules_after("validate", bad)
    assert code == 2 and heavy == []

"""The jupytext notebooks parse as notebooks and run end to end on a tiny configuration.

Each notebook is converted with jupytext (when installed; the percent-format ``.py`` file itself
otherwise, which is the same code), its code cells are joined into one script, and the script runs
in a fresh ``python`` with the Agg backend on the CPU. The tour simulates 4 trials of 6 s, the
rollout shape of the tiny sweep of ``test_report.py``, so through the session's shared JAX
compilation cache only one of them compiles. The sweep-analysis notebook reads a copy of that
tiny results directory (``SEGWALK_RESULTS``) and writes its report.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_report import TINY_SHAPE, build_tiny_results, subprocess_env

pytestmark = pytest.mark.slow  # the notebooks simulate and report

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
NAMES = ("tour.py", "sweep_analysis.py")


def _script(name: str) -> str:
    """The notebook's code cells as one script (via jupytext when available)."""
    path = NOTEBOOKS / name
    try:
        import jupytext
    except ImportError:
        return path.read_text()
    nb = jupytext.read(path)
    return "\n\n".join(cell.source for cell in nb.cells if cell.cell_type == "code") + "\n"


def _run(name: str, tmp_path: Path, env: dict, timeout: int = 480) -> str:
    script = tmp_path / f"{Path(name).stem}_script.py"
    script.write_text(_script(name))
    proc = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=timeout
    )
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"{name} failed:\n{output[-6000:]}"
    return output


@pytest.mark.parametrize("name", NAMES)
def test_notebook_is_a_valid_jupytext_notebook(name):
    jupytext = pytest.importorskip("jupytext")
    nbformat = pytest.importorskip("nbformat")
    nb = jupytext.read(NOTEBOOKS / name)
    nbformat.validate(nb)
    kinds = [cell.cell_type for cell in nb.cells]
    assert kinds.count("markdown") >= 4 and kinds.count("code") >= 5, kinds
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# ")


def test_tour_runs(tmp_path, tmp_path_factory):
    env = subprocess_env(tmp_path_factory)
    env.update(
        SEGWALK_TOUR_SECONDS=str(TINY_SHAPE["seconds"]),
        SEGWALK_TOUR_TRIALS=str(TINY_SHAPE["batch"]),
        SEGWALK_TOUR_SEGMENTS=str(TINY_SHAPE["segments"]),
    )
    out = _run("tour.py", tmp_path, env)
    assert "3 segments, 4 trials of 6 s on flat terrain" in out
    assert "gait period (s):" in out


def test_sweep_analysis_runs(tmp_path, tmp_path_factory):
    results = tmp_path / "results"
    shutil.copytree(build_tiny_results(tmp_path_factory), results)
    env = subprocess_env(tmp_path_factory)
    env.update(SEGWALK_RESULTS=str(results), SEGWALK_WRITE_REPORT="1")
    out = _run("sweep_analysis.py", tmp_path, env)
    assert "sweep 'tiny': complete, 8 trials, 4 cases" in out
    assert "varied parameters: ['delta_phi']" in out
    assert (results / "report.md").is_file()
    assert (results / "figures" / "fig1_synchronisation.png").stat().st_size > 2000

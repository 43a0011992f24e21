"""Sweeps: TOML sweep files (checked in ``schema``, planned in ``config``), results directories
(``store``) and the engine.

Typical use::

    from segwalk_mjx.sweep import load_sweep, run_sweep
    sweep = load_sweep("sweeps/quick.toml")
    run_sweep(sweep, "results/quick")

or the console entry point ``segwalk run sweeps/quick.toml --out results/quick``.
"""

from segwalk_mjx.sweep.checks import status
from segwalk_mjx.sweep.config import Case, Chunk, Sweep, SweepError, UserError, load_sweep, sweep_from_dict
from segwalk_mjx.sweep.engine import resume_sweep, run_sweep
from segwalk_mjx.sweep.runtime import Runtime, configure_runtime
from segwalk_mjx.sweep.store import ResultsDir

__all__ = [
    "Case",
    "Chunk",
    "ResultsDir",
    "Runtime",
    "Sweep",
    "SweepError",
    "UserError",
    "configure_runtime",
    "load_sweep",
    "resume_sweep",
    "run_sweep",
    "status",
    "sweep_from_dict",
]

"""CPU sub-batch sizes: fixed per robot, and small enough for jaxlib's serial LAPACK path."""

import numpy as np
import pytest

from segwalk_mjx.control.params import ControllerParams
from segwalk_mjx.model.builder import RobotConfig, build_model
from segwalk_mjx.sim.rollout import CPU_BATCH_BLOCK, LAPACK_PARALLEL_WORK, auto_batch_block, simulate, trial_keys
from segwalk_mjx.sim.simulator import Simulator


@pytest.mark.parametrize("segments", [2, 3, 4, 5, 8, 16, 32])
def test_cpu_sub_batch_keeps_every_batched_cholesky_serial(segments):
    nv = build_model(RobotConfig(segments)).nv
    block = auto_batch_block("cpu", nv)
    assert 1 <= block <= CPU_BATCH_BLOCK
    # jaxlib's estimate for an nv x nv Cholesky is nv^3/3 flops; a batch of 1 never splits.
    assert block == 1 or block * (nv**3 // 3) < LAPACK_PARALLEL_WORK
    assert auto_batch_block("gpu", nv) == 0  # accelerators run the whole chunk as one batch
    if segments <= 4:
        assert block == CPU_BATCH_BLOCK


def test_negative_sub_batch_is_refused():
    with pytest.raises(ValueError, match="batch_block"):
        Simulator(batch_block=-1)


def _linalg_batches(jaxpr, found):
    """Leading (batch) size of every Cholesky in ``jaxpr`` and its sub-jaxprs."""
    from jax.extend.core import ClosedJaxpr, Jaxpr

    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "cholesky":
            shape = eqn.invars[0].aval.shape
            found.append((int(np.prod(shape[:-2])), shape[-1]))
        for v in eqn.params.values():
            for sub in v if isinstance(v, (tuple, list)) else (v,):
                if isinstance(sub, ClosedJaxpr):
                    _linalg_batches(sub.jaxpr, found)
                elif isinstance(sub, Jaxpr):
                    _linalg_batches(sub, found)
    return found


def test_a_large_chunk_reaches_lapack_only_in_sub_batches(sim3, monkeypatch):
    """Before sub-batches a 100-trial chunk factorised 100 29x29 matrices per call, over the
    threshold where jaxlib splits the call and waits on the thread pool (the CPU hang)."""
    import functools

    import jax

    dispatched = []
    monkeypatch.setattr(sim3, "_dispatch", lambda args, n_samples: dispatched.append(args))  # record, do not run
    sim3.launch(trial_keys(0, np.arange(100)), ControllerParams(), np.zeros(100, np.int32))
    monkeypatch.undo()
    assert len(dispatched) == 13 and {len(a[2]) for a in dispatched} == {8}  # 100 trials -> 13 x 8
    found = _linalg_batches(jax.make_jaxpr(functools.partial(simulate, sim3.cfg, sim3.mx))(*dispatched[0]).jaxpr, [])
    assert found, "no Cholesky in the rollout: update this test"
    for batch, n in found:
        assert batch == 8 and batch * (n**3 // 3) < LAPACK_PARALLEL_WORK, (batch, n)

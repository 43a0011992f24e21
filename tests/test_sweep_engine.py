"""The sweep engine end to end, through the ``segwalk`` command in subprocesses.

One tiny configuration for most runs (3 segments, 6 s, 25 Hz observations) and two chunk sizes
(4 and 7); on CPU a chunk runs as sub-batches of 8 trials through one compiled program, so both
share one compilation. The subprocesses share one persistent compilation cache
(``$SEGWALK_TEST_CACHE_DIR`` to keep it across sessions), so later runs load the compiled code
in seconds. A second configuration (100 trials of 1 s) runs chunk sizes 7, 16 and 100.

The sweep: 2 terrains x 2 psi_max values = 4 cases x 8 trials, random delta_phi per trial,
Phasers fitted on the first 5 trials of each case (chunk size 4 < 5 streams the calibration
blocks over two chunks; 7 closes chunks early so blocks never straddle). Forced divergence
(hidden ``--nan-trials``): trial 9 (a calibration trial of case 1), 14 (an ordinary trial) and
24-28 (the whole calibration block of case 3, so its Phaser cannot be fitted).
"""

import json
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

pytestmark = pytest.mark.slow  # whole sweeps in subprocesses

SWEEP = """
[sweep]
name = "engine-test"
seed = 7
trials = 8
chunk_size = 4
duration_s = 6.0
[robot]
segments = 3
[sim]
obs_every = 20
[terrain]
kinds = ["flat", "rough"]
[params]
psi_max = [0.58, 0.6]
delta_phi = {uniform = [0.4, 0.7]}
[metrics]
calibration_trials = 5
[output]
timeseries_trials = 2
"""
NAN_TRIALS = [9, 14, 24, 25, 26, 27, 28]
# Seeds of the stop delays: a failure names its delays, and the same seed reproduces them.
KILL_SEED, SIGNAL_SEED = 14, 15
N_TRIALS = 32


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    e = dict(os.environ)
    e["JAX_PLATFORMS"] = "cpu"
    e["SEGWALK_CACHE_DIR"] = os.environ.get("SEGWALK_TEST_CACHE_DIR") or str(tmp_path_factory.mktemp("jax_cache"))
    e.pop("XLA_FLAGS", None)  # the CLI adds its deterministic-CPU flag itself
    return e


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("engine")
    (d / "sweep.toml").write_text(SWEEP)
    return d


def segwalk(env, *args, timeout=900):
    cmd = [sys.executable, "-m", "segwalk_mjx.cli", *map(str, args)]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


def run_cmd(workdir, out, chunk_size, sweep_file=None):
    return [
        "run",
        sweep_file or workdir / "sweep.toml",
        "--out",
        out,
        "--chunk-size",
        chunk_size,
        "--nan-trials",
        ",".join(map(str, NAN_TRIALS)),
        "--no-progress",
    ]


@pytest.fixture(scope="module")
def run4(env, workdir):
    out = workdir / "r4"
    t = time.time()
    res = segwalk(env, *run_cmd(workdir, out, 4))
    assert res.returncode == 0, res.stderr
    print(f"chunk size 4 run: {time.time() - t:.1f} s")
    return out, res


@pytest.fixture(scope="module")
def run7(env, workdir):
    out = workdir / "r7"
    t = time.time()
    # Also the accelerator code path: chunk k is summarised in a worker while k+1 simulates.
    res = segwalk({**env, "SEGWALK_OVERLAP": "1"}, *run_cmd(workdir, out, 7))
    assert res.returncode == 0, res.stderr
    print(f"chunk size 7 run: {time.time() - t:.1f} s")
    return out, res


def table(out):
    return pd.read_parquet(out / "trials.parquet")


def test_chunk_size_invariance(run4, run7):
    a, b = table(run4[0]), table(run7[0])
    assert len(a) == N_TRIALS
    # Simulation results are bit-identical; float64 metrics agree to rounding (numpy reductions
    # over sub-batches of different sizes), well inside assert_frame_equal's tolerance.
    pd.testing.assert_frame_equal(a, b)
    for col in ("trial_id", "case_id", "diverged", "diverged_step", "fell", "phase_ok", "speed_mps"):
        assert (
            np.array_equal(a[col].to_numpy(), b[col].to_numpy(), equal_nan=True)
            if a[col].dtype.kind == "f"
            else (a[col] == b[col]).all()
        ), col
    floats = a.select_dtypes("float64").columns
    x, y = a[floats].to_numpy(), b[floats].to_numpy()
    assert np.array_equal(np.isnan(x), np.isnan(y))
    assert np.nanmax(np.abs(x - y) / np.maximum(np.abs(x), 1e-9)) < 1e-12
    assert json.loads((run7[0] / "manifest.json").read_text())["sessions"][0]["overlap"] is True
    assert json.loads((run4[0] / "manifest.json").read_text())["sessions"][0]["overlap"] is False
    # The Phasers are fitted on the same trials: identical.
    for case in range(4):
        with (
            np.load(run4[0] / "phasers" / f"case_{case:06d}.npz") as p,
            np.load(run7[0] / "phasers" / f"case_{case:06d}.npz") as q,
        ):
            assert p.files == q.files
            for k in p.files:
                assert np.array_equal(p[k], q[k]), (case, k)


def test_random_offset_reruns_one_case_of_a_sweep_trial_for_trial(env, workdir, run4):
    """Case 2 (rough, psi_max 0.58: trials 16-23) on its own with random_offset = 16 simulates the
    same trials and fits the same Phaser: every number of its table is the whole sweep's."""
    one_case = SWEEP.replace("seed = 7", "seed = 7\nrandom_offset = 16")
    one_case = one_case.replace('kinds = ["flat", "rough"]', 'kinds = ["rough"]').replace(
        "psi_max = [0.58, 0.6]", "psi_max = 0.58"
    )
    (workdir / "one_case.toml").write_text(one_case)
    out = workdir / "one_case"
    res = segwalk(env, "run", workdir / "one_case.toml", "--out", out, "--chunk-size", 4, "--no-progress")
    assert res.returncode == 0, res.stderr
    a = table(run4[0]).set_index("trial_id").loc[16:23].reset_index(drop=True)
    b = table(out).reset_index(drop=True)
    assert len(b) == 8 and (b["trial_id"].to_numpy() == np.arange(8)).all()
    floats = [c for c in a.select_dtypes("float64").columns if c in b]
    x, y = a[floats].to_numpy(), b[floats].to_numpy()
    assert np.array_equal(np.isnan(x), np.isnan(y)) and np.isfinite(y[:, floats.index("steady_error_mean_rad")]).all()
    assert np.nanmax(np.abs(x - y) / np.maximum(np.abs(x), 1e-9)) < 1e-12
    # compare sees one Phaser calibration block (delta_phi, drawn per trial, left out of the case key).
    from segwalk_mjx.report.compare import compare_tables

    whole, alone = (table(d).drop(columns="delta_phi") for d in (run4[0], out))
    rows, _ = compare_tables(whole, alone, calibration_trials=(5, 5), random_offsets=(0, 16))
    assert len(rows) == 5 and rows["same_phaser_trials"].all() and rows["agree"].all(), rows
    rows, _ = compare_tables(whole, alone, calibration_trials=(5, 5))
    assert not rows["same_phaser_trials"].any()


def test_outputs(env, run4):
    out, res = run4
    df = table(out)
    from segwalk_mjx.control.params import PARAM_NAMES
    from segwalk_mjx.metrics.gait import SUMMARY_KEYS

    for col in ("trial_id", "seed", "case_id", "n_segments", "terrain", *PARAM_NAMES, *SUMMARY_KEYS):
        assert col in df.columns, col
    assert np.array_equal(df["trial_id"], np.arange(N_TRIALS))
    assert (df["seed"] == 7).all() and (df["n_segments"] == 3).all()
    assert list(df["terrain"][::8]) == ["flat", "flat", "rough", "rough"]
    assert np.allclose(df["psi_max"][::8], [0.58, 0.6, 0.58, 0.6])
    draws = [np.random.default_rng([7, t]).uniform(0.4, 0.7) for t in range(N_TRIALS)]
    assert np.array_equal(df["delta_phi"], draws)
    ok = ~df["diverged"]
    assert np.isfinite(df.loc[ok, "speed_mps"]).all() and np.isfinite(df.loc[ok, "height_mean_m"]).all()
    assert np.isfinite(df.loc[ok & df["phase_ok"], "period_s"]).all()

    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete" and manifest["end_time"] and manifest["wall_s"] > 0
    assert len(manifest["sweep_hash"]) == 64 and manifest["sweep"]["sweep"]["chunk_size"] == 4
    assert manifest["results"]["trials"] == N_TRIALS
    for name in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy"):
        assert manifest["versions"][name]
    assert manifest["device"]["device_count"] >= 1 and manifest["device"]["device_kind"]
    assert "xla_cpu_max_isa" in manifest["xla_flags"]
    ledger = [json.loads(line) for line in (out / "ledger.jsonl").read_text().splitlines()]
    assert sorted(e["chunk"] for e in ledger) == list(range(manifest["counts"]["chunks"]))
    assert sum(e["trials"] for e in ledger) == N_TRIALS
    # Each chunk's rollout came back before its rows were written, after it was launched.
    assert all(e["t"] - e["wall_s"] - 0.01 <= e["collected_t"] <= e["t"] for e in ledger)
    kept = sorted(p.name for p in (out / "timeseries").iterdir())
    assert kept == [f"trial_{t:06d}.npz" for t in (0, 1, 8, 9, 16, 17, 24, 25)]
    with np.load(out / "timeseries" / "trial_000016.npz") as z:
        assert z["seg_pos"].shape == (150, 3, 3) and z["time"].shape == (150,)
        assert int(z["trial_id"]) == 16 and str(z["terrain"]) == "rough"
        assert float(z["param_delta_phi"]) == draws[16]
    assert not list(out.rglob(".*.tmp*"))

    st = segwalk(env, "status", out)
    assert st.returncode == 0 and "complete" in st.stdout and f"trials {N_TRIALS}/{N_TRIALS}" in st.stdout
    again = segwalk(env, *run_cmd(out.parent, out, 4))
    assert again.returncode == 0 and "nothing to do" in again.stderr


def test_forced_divergence_is_flagged(run4):
    out, res = run4
    df = table(out).set_index("trial_id")
    assert df.loc[NAN_TRIALS, "diverged"].all()
    assert (df.loc[NAN_TRIALS, "diverged_step"] == 0).all()
    assert df.loc[NAN_TRIALS, ["speed_mps", "height_mean_m", "period_s"]].isna().all().all()
    assert not df.loc[NAN_TRIALS, "fell"].any()
    others = df.index.difference(NAN_TRIALS)
    assert not df.loc[others, "diverged"].any()
    # Case 3 lost its whole calibration block: no Phaser, phase metrics NaN, the rest still there.
    with np.load(out / "phasers" / "case_000003.npz") as z:
        assert bool(z["failed"])
    rest3 = [29, 30, 31]
    assert not df.loc[rest3, "phase_ok"].any()
    assert df.loc[rest3, ["period_s", "lock_time_periods", "steady_error_mean_rad"]].isna().all().all()
    assert np.isfinite(df.loc[rest3, "speed_mps"]).all()
    assert df.loc[[0, 8, 16], "phase_ok"].all()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["results"]["diverged"] == len(NAN_TRIALS)
    assert manifest["results"]["phase_failed_cases"] == 1
    assert res.stderr.count("Phaser fit failed for case") == 1  # warned once
    assert f"{len(NAN_TRIALS)} of {N_TRIALS} trials diverged" in res.stderr


def test_kill_and_resume(env, workdir, run4):
    sweep_file = workdir / "kill.toml"  # same sweep, its own file
    sweep_file.write_text(SWEEP)
    out = workdir / "killed"
    log = open(workdir / "killed.log", "w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "segwalk_mjx.cli", *map(str, run_cmd(workdir, out, 4, sweep_file))],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    ledger = out / "ledger.jsonl"
    deadline = time.time() + 600
    while time.time() < deadline and proc.poll() is None:
        if ledger.is_file() and ledger.read_text().count("\n") >= 1:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "run ended before any chunk was in the ledger"
    delay = random.Random(KILL_SEED).uniform(0.0, 3.0)
    print(f"killing {delay:.2f} s after the first ledger line (seed {KILL_SEED})")
    time.sleep(delay)
    assert proc.poll() is None, "run finished before the kill; make the sweep longer"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    log.close()
    done = ledger.read_text().count("\n")
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "running" and not (out / "trials.parquet").exists()
    assert 1 <= done < manifest["counts"]["chunks"]

    st = segwalk(env, "status", out)
    assert st.returncode == 0 and "interrupted" in st.stdout and "segwalk resume" in st.stdout
    again = segwalk(env, *run_cmd(workdir, out, 4, sweep_file))
    assert again.returncode == 2 and "segwalk resume" in again.stderr
    # A look at the chunks done so far: refused without --partial, labelled partial with it; the
    # resume below then finishes the directory as if no report had been written.
    early = segwalk(env, "report", out)
    assert early.returncode == 2 and "--partial" in early.stderr
    early = segwalk(env, "report", "--partial", out)
    assert early.returncode == 0, early.stderr
    assert "running (partial: rows from chunk tables)" in (out / "report.md").read_text()

    # A chunk table cut short after the kill (the repro): named, re-run, no dead end.
    damage(out / "chunks" / "chunk_00000.parquet", 13317)
    st = segwalk(env, "status", out)
    assert f"chunks {done - 1}/" in st.stdout and "damaged: chunks/chunk_00000.parquet: truncated" in st.stdout

    res = segwalk(env, "resume", out, "--no-progress")
    assert res.returncode == 0, res.stderr
    assert f"damaged: {out / 'chunks' / 'chunk_00000.parquet'}: truncated (13317 of " in res.stderr
    assert f"{done - 1} of {manifest['counts']['chunks']} chunks done" in res.stderr
    resumed = table(out)
    assert resumed["trial_id"].is_unique and len(resumed) == N_TRIALS
    pd.testing.assert_frame_equal(resumed, table(run4[0]), check_exact=True)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete" and len(manifest["sessions"]) == 2
    # Same sub-batch sizes in both sessions, and no warning that the runtime changed.
    assert manifest["sessions"][1]["batch_block"] == manifest["sessions"][0]["batch_block"] == {"3": 8}
    assert "differs from the run's first" not in res.stderr
    entries = [json.loads(line) for line in ledger.read_text().splitlines()]
    # Every chunk once, plus the damaged chunk 0 again, by the resume.
    assert sorted(e["chunk"] for e in entries) == sorted([0, *range(manifest["counts"]["chunks"])])
    assert [e["session"] for e in entries if e["chunk"] == 0] == [0, 1]


def damage(path, size=None):
    """Cut a file short, as a full disk or a copy cut off would (``truncate -s``)."""
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size // 2 if size is None else size)


def test_damaged_files_are_named_and_rerun(env, workdir, run4):
    """Every file of a results directory is checked when read: a truncated chunk table, Phaser,
    time series and trials.parquet are each reported by name, and one resume repairs them all
    to the very results of the undamaged run (this resume used to fail with ArrowInvalid for ever)."""
    import shutil

    ref = run4[0]
    out = workdir / "damaged"
    shutil.copytree(ref, out)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["counts"]["chunks"] > 3
    damage(out / "chunks" / "chunk_00003.parquet", 13317)  # the repro
    damage(out / "phasers" / "case_000001.npz")
    damage(out / "timeseries" / "trial_000017.npz")
    damage(out / "trials.parquet")
    damage(out / "sweep.toml")
    names = [
        "chunks/chunk_00003.parquet",
        "phasers/case_000001.npz",
        "timeseries/trial_000017.npz",
        "trials.parquet",
        "sweep.toml",
    ]
    read_by_report = names[1:4]

    st = segwalk(env, "status", out)
    assert st.returncode == 0, st.stderr
    assert "complete but damaged" in st.stdout and f"segwalk resume {out}" in st.stdout
    for name in names:
        assert f"damaged: {name}: " in st.stdout, (name, st.stdout)
    st = segwalk(env, "status", out, "--json")
    assert sorted(json.loads(st.stdout)["damaged"]) == sorted(names)

    rep = segwalk(env, "report", out)
    assert rep.returncode == 2 and "Traceback" not in rep.stderr
    for name in read_by_report:
        assert str(out / name) in rep.stderr, rep.stderr
    assert f"segwalk resume {out}" in rep.stderr

    res = segwalk(env, "resume", out, "--no-progress")
    assert res.returncode == 0, res.stderr
    for name in names:
        assert f"damaged: {out / name}: " in res.stderr, (name, res.stderr)
    pd.testing.assert_frame_equal(table(out), table(ref), check_exact=True)
    for name in names[1:3]:
        with np.load(out / name) as a, np.load(ref / name) as b:
            assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files), name
    assert (out / "sweep.toml").read_bytes() == (ref / "sweep.toml").read_bytes()
    st = segwalk(env, "status", out)
    assert st.returncode == 0 and "): complete" in st.stdout and "damaged" not in st.stdout, st.stdout
    again = segwalk(env, "resume", out)
    assert again.returncode == 0 and "already complete" in again.stderr


def _wait_for(predicate, proc, timeout=600):
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def _stop_line(stderr: str) -> str:
    """The one line a stop prints, after at most the command's own log lines."""
    lines = stderr.splitlines()
    assert lines, stderr
    assert "Traceback" not in stderr and "Exception ignored" not in stderr, stderr
    assert all(line.startswith(("resuming ", "damaged: ")) for line in lines[:-1]), stderr
    return lines[-1]


def test_signals_stop_with_one_line_and_a_resumable_dir(env, workdir, run4):
    """Ctrl-C at any moment (imports, compile, simulation) and SIGTERM: one line, exit 130 / 143,
    the session in the manifest, and a directory that resumes to the same table."""
    out = workdir / "signals"
    manifest_path, ledger = out / "manifest.json", out / "ledger.jsonl"
    run = [sys.executable, "-m", "segwalk_mjx.cli", *map(str, run_cmd(workdir, out, 4))]
    resume = [sys.executable, "-m", "segwalk_mjx.cli", "resume", str(out), "--no-progress"]

    def start(cmd):
        return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def sessions():
        return json.loads(manifest_path.read_text())["sessions"] if manifest_path.is_file() else []

    rng = random.Random(SIGNAL_SEED)
    # During the first seconds (imports, JAX start; Ctrl-C was ignored 6 times in 10 there).
    for delay in (0.3, 1.0, 1.8, 2.6):
        proc = start(run)
        time.sleep(delay + rng.uniform(0, 0.3))
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 130, (delay, stderr)
        line = _stop_line(stderr)
        assert stdout == "" and line.startswith("segwalk: interrupted (Ctrl-C)"), line
        if manifest_path.is_file():  # it got as far as starting the run
            assert line.endswith(f"continue with `segwalk resume {out}`"), line
            assert sessions()[-1]["status"] == "interrupted" and sessions()[-1]["signal"] == "interrupted (Ctrl-C)"
            break
        assert "start again" in line and not ledger.exists()

    # SIGTERM while JAX starts, compiles or runs the first chunk.
    before = len(sessions())
    proc = start(resume if before else run)
    assert _wait_for(lambda: len(sessions()) > before, proc)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 143, stderr
    assert _stop_line(stderr) == f"segwalk: terminated (SIGTERM); continue with `segwalk resume {out}`"
    assert sessions()[-1]["status"] == "interrupted" and sessions()[-1]["signal"] == "terminated (SIGTERM)"

    # Ctrl-C in the middle of a resumed run, while a chunk simulates (the main thread is in XLA).
    proc = start(resume)
    assert _wait_for(lambda: ledger.is_file() and ledger.read_text().count("\n") >= 1, proc)
    time.sleep(rng.uniform(0.5, 2.0))
    t = time.time()
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert time.time() - t < 10  # not after the chunk or the run
    assert proc.returncode == 130, stderr
    assert _stop_line(stderr) == f"segwalk: interrupted (Ctrl-C); continue with `segwalk resume {out}`"
    assert [s["status"] for s in sessions()][-2:] == ["interrupted", "interrupted"]
    assert json.loads(manifest_path.read_text())["status"] == "running"

    res = segwalk(env, "resume", out, "--no-progress")
    assert res.returncode == 0, res.stderr
    pd.testing.assert_frame_equal(table(out), table(run4[0]), check_exact=True)
    assert sessions()[-1]["status"] == "complete"


# 100 trials of 1 s with the physics of sweeps/quick.toml: before CPU sub-batches, chunk size 100
# hung for ever here (two batched Choleskys in jaxlib's parallel LAPACK path deadlocked the
# two-thread XLA pool) and chunk size 16 gave other numbers than 7.
BIG_SWEEP = """
[sweep]
name = "big-chunks"
seed = 11
trials = 50
chunk_size = 100
duration_s = 1.0
[robot]
segments = 3
[physics]
iterations = 4
ls_iterations = 8
[terrain]
kinds = ["flat", "rough"]
[params]
delta_phi = {uniform = [0.4, 0.7]}
[metrics]
transient_s = 0.2
[output]
timeseries_trials = 50
"""


@pytest.fixture(scope="module")
def big_runs(env, workdir):
    (workdir / "big.toml").write_text(BIG_SWEEP)
    runs = {}
    for size in (100, 7, 16):
        out = workdir / f"big{size}"
        t = time.time()
        res = segwalk(
            env, "run", workdir / "big.toml", "--out", out, "--chunk-size", size, "--no-progress", timeout=600
        )
        assert res.returncode == 0, res.stderr
        print(f"100 trials at chunk size {size}: {time.time() - t:.1f} s")
        runs[size] = out
    return runs


def test_large_chunk_finishes_and_any_chunk_size_gives_the_same_table(big_runs):
    # The simulation is bit-identical: every kept time series (all 100 trials) at every chunk size.
    for tid in range(100):
        name = f"trial_{tid:06d}.npz"
        with np.load(big_runs[7] / "timeseries" / name) as ref:
            for size in (16, 100):
                with np.load(big_runs[size] / "timeseries" / name) as z:
                    assert z.files == ref.files
                    for k in ref.files:
                        assert np.array_equal(z[k], ref[k], equal_nan=ref[k].dtype.kind == "f"), (size, tid, k)
    tables = {size: table(out) for size, out in big_runs.items()}
    ref = tables[7]
    assert np.array_equal(ref["trial_id"], np.arange(100))
    assert np.isfinite(ref["speed_mps"]).all() and ref["phase_ok"].sum() >= 50  # real numbers compared
    floats = ref.select_dtypes("float64").columns
    for size in (16, 100):
        other = tables[size]
        assert list(other.columns) == list(ref.columns)
        for col in ref.columns.difference(floats):
            assert (other[col] == ref[col]).all(), (size, col)
        # Host metrics (float64 numpy over per-case sub-batches of other sizes) agree to rounding.
        x, y = ref[floats].to_numpy(), other[floats].to_numpy()
        assert np.array_equal(np.isnan(x), np.isnan(y))
        assert np.nanmax(np.abs(x - y) / np.maximum(np.abs(x), 1e-9)) < 1e-12, size
    manifest = json.loads((big_runs[100] / "manifest.json").read_text())
    assert manifest["counts"]["chunks"] == 1 and manifest["runtime"]["batch_block"] == {"3": 8}
    dep = manifest["results_depend_on"]
    assert dep["platform"] == "cpu" and dep["chunk_size_independent"] is True and dep["batch_block"] == {"3": 8}
    assert "xla_cpu_max_isa" in dep["xla_flags"] and dep["versions"]["jaxlib"]


def test_resume_keeps_the_recorded_sub_batch_size(env, workdir, big_runs):
    """A run stopped after its last chunk: resume keeps the manifest's sub-batch sizes and says
    when they differ from those its results were made with."""
    import shutil

    out = workdir / "big_resumed"
    shutil.copytree(big_runs[16], out)
    (out / "trials.parquet").unlink()
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["status"] = "running"
    manifest["runtime"]["batch_block"] = {"3": 4}
    started_at = manifest["git"]
    manifest["git"] = {"commit": "0" * 40, "dirty": False}  # as if the run had started at other code
    (out / "manifest.json").write_text(json.dumps(manifest))
    res = segwalk(env, "resume", out, "--no-progress")
    assert res.returncode == 0, res.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["sessions"][-1]["git"] == started_at
    assert f"the run started at {'0' * 12}; chunks simulated now come from that code" in res.stderr
    assert manifest["sessions"][-1]["batch_block"] == {"3": 4}
    assert manifest["sessions"][-1]["results_depend_on"]["batch_block"] == {"3": 4}
    assert "differs from the run's first in batch_block" in res.stderr
    pd.testing.assert_frame_equal(table(out), table(big_runs[16]), check_exact=True)  # rows as written

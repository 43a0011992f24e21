"""The ``segwalk`` command line: validate, model, status and every user error (exit code 2).

All in-process and without simulation: errors are raised before JAX is configured, and results
directories are set up with ``start_results_dir`` (what ``run`` writes before its first chunk).
"""

import json
import time
from pathlib import Path

import pytest

from segwalk_mjx import cli
from segwalk_mjx.sweep.config import load_sweep
from segwalk_mjx.sweep.engine import start_results_dir
from segwalk_mjx.sweep.store import ResultsDir

SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"

GOOD = """
[sweep]
name = "cli"
trials = 3
chunk_size = 2
duration_s = 4.0
[terrain]
kinds = ["flat", "rough"]
"""


def segwalk(capsys, *args):
    code = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def good(tmp_path):
    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    return path


def started_dir(path: Path, sweep_file: Path) -> ResultsDir:
    """A results directory as `segwalk run` leaves it after a kill before its first chunk."""
    sweep = load_sweep(sweep_file)
    store = ResultsDir(path)
    store.create()
    start_results_dir(sweep, store, sweep_text=sweep_file.read_text(), sweep_file=str(sweep_file))
    return store


@pytest.mark.parametrize("name", ["quick", "paper", "table1"])
def test_validate_shipped(capsys, name):
    code, out, err = segwalk(capsys, "validate", SWEEPS / f"{name}.toml")
    assert code == 0, err
    assert f"sweep '{name}'" in out and "total trials" in out and "chunks" in out


def test_validate_overrides(capsys, good):
    code, out, _ = segwalk(capsys, "validate", good, "--trials", 10, "--chunk-size", 3)
    assert code == 0
    assert "trials per case 10" in out and "of 3 trials" in out


def test_fewer_trials_than_the_files_chunk_plan_a_chunk_size_without_padding(capsys):
    # paper.toml's chunk_size 1000 at --trials 8 would pad the hill and the stairs 8 -> 1000.
    code, out, _ = segwalk(capsys, "validate", SWEEPS / "paper.toml", "--trials", 8)
    assert code == 0
    assert "chunks 10 of 8 trials" in out and "padding:" not in out and "of them padding" not in out
    assert "note: --trials 8: the file's chunk_size 1000 is larger than the 24 trials" in out
    # --chunk-size still wins, and without --trials the file's size stands.
    code, out, _ = segwalk(capsys, "validate", SWEEPS / "paper.toml", "--trials", 8, "--chunk-size", 24)
    assert "of 24 trials" in out and "note:" not in out
    code, out, _ = segwalk(capsys, "validate", SWEEPS / "paper.toml")
    assert "chunks 10 of 1000 trials" in out and "note:" not in out


@pytest.mark.parametrize(
    "body,field",
    [
        ("[sweep]\ntrails = 3\n", "unknown key sweep.trails"),
        ("[sweeps]\ntrials = 3\n", "unknown section [sweeps]"),
        ("[params]\npsi_maxx = 0.3\n", "unknown key params.psi_maxx"),
        ('[sweep]\ntrials = "3"\n', "sweep.trials"),
        ("[robot]\nsegments = 2.5\n", "robot.segments"),
        ("[params]\npsi_thres = 0.7\n", "params.psi_thres"),
        ("[params]\npsi_max = 0.9\n", "params.psi_max"),
        ('[terrain]\nkinds = ["ice"]\n', "terrain.kinds"),
        ("[sweep]\nduration_s = 7200\n", "sweep.duration_s"),
        ("[physics]\niterations = 0\n", "physics.iterations"),
    ],
)
def test_bad_sweep_names_field_exit_2(capsys, tmp_path, body, field):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    for cmd in (["validate", path], ["run", path, "--out", tmp_path / "out"]):
        code, out, err = segwalk(capsys, *cmd)
        assert code == 2
        assert field in err, err
        assert "Traceback" not in err
    assert not (tmp_path / "out").exists()  # nothing created for a bad sweep


def test_every_error_listed(capsys, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[sweep]\ntrials = 0\nchunk_size = -1\n[terrain]\nkinds = ["lava"]\n[params]\npsi_max = 2.0\n')
    code, _, err = segwalk(capsys, "validate", path)
    assert code == 2
    assert "4 errors" in err
    for field in ("sweep.trials", "sweep.chunk_size", "terrain.kinds", "params.psi_max"):
        assert f"  {field}" in err


def test_bad_override_exit_2(capsys, good):
    code, _, err = segwalk(capsys, "validate", good, "--trials", 0)
    assert code == 2 and "--trials" in err


def test_debug_shows_traceback(capsys, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[sweep]\ntrials = 0\n")
    code, _, err = segwalk(capsys, "--debug", "validate", path)
    assert code == 2 and "Traceback" in err
    code, _, err = segwalk(capsys, "validate", path, "--debug")
    assert code == 2 and "Traceback" in err


def test_run_unwritable_out(capsys, tmp_path, good):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for out in (blocker, blocker / "sub"):
        code, _, err = segwalk(capsys, "run", good, "--out", out)
        assert code == 2
        assert "cannot write results directory" in err and "--out" in err, err
        assert "Traceback" not in err


def test_run_out_holding_another_sweep(capsys, tmp_path, good):
    other = tmp_path / "other.toml"
    other.write_text(GOOD.replace("trials = 3", "trials = 5"))
    started_dir(tmp_path / "res", other)
    code, _, err = segwalk(capsys, "run", good, "--out", tmp_path / "res")
    assert code == 2
    assert "--out" in err and "another sweep" in err and "segwalk resume" in err, err


def test_run_out_holding_same_unfinished_sweep(capsys, tmp_path, good):
    started_dir(tmp_path / "res", good)
    code, _, err = segwalk(capsys, "run", good, "--out", tmp_path / "res")
    assert code == 2
    assert "unfinished run of this sweep" in err and f"segwalk resume {tmp_path / 'res'}" in err, err


def test_run_out_not_empty(capsys, tmp_path, good):
    (tmp_path / "res").mkdir()
    (tmp_path / "res" / "notes.txt").write_text("mine")
    code, _, err = segwalk(capsys, "run", good, "--out", tmp_path / "res")
    assert code == 2 and "not empty" in err and "--out" in err


def test_resume_after_sweep_changed(capsys, tmp_path, good):
    started_dir(tmp_path / "res", good)
    good.write_text(GOOD.replace("trials = 3", "trials = 4"))
    code, _, err = segwalk(capsys, "resume", tmp_path / "res")
    assert code == 2
    assert "changed since the run started" in err and "sweep.trials 3 -> 4" in err, err
    # An explicitly given sweep file is checked too.
    other = tmp_path / "other.toml"
    other.write_text(GOOD.replace('kinds = ["flat", "rough"]', 'kinds = ["rough"]'))
    good.write_text(GOOD)
    code, _, err = segwalk(capsys, "resume", tmp_path / "res", "--sweep", other)
    assert code == 2 and "terrain.kinds" in err, err


def test_resume_after_stored_sweep_edited(capsys, tmp_path, good):
    store = started_dir(tmp_path / "res", good)
    manifest = json.loads(store.manifest_path.read_text())
    manifest["sweep"]["sweep"]["trials"] = 9
    store.manifest_path.write_text(json.dumps(manifest))
    code, _, err = segwalk(capsys, "resume", tmp_path / "res")
    assert code == 2 and "modified" in err and "manifest.json" in err


def test_resume_not_a_results_dir(capsys, tmp_path):
    code, _, err = segwalk(capsys, "resume", tmp_path)
    assert code == 2 and "manifest.json" in err
    code, _, err = segwalk(capsys, "resume", tmp_path / "missing")
    assert code == 2 and "not a directory" in err


def finish_chunk(store: ResultsDir, sweep, chunk, t: float, session: int = 0, diverged: int = 0):
    """A chunk as the engine records it: its table, then a ledger line with the table's record."""
    import pandas as pd

    record = store.write_chunk(chunk.chunk_id, pd.DataFrame(sweep.trial_table(chunk.trial_ids)))
    store.append_ledger(
        {
            "chunk": chunk.chunk_id,
            "trials": len(chunk.trial_ids),
            "diverged": diverged,
            "fell": 0,
            "t": t,
            "wall_s": 2.0,
            "session": session,
            "files": {store.relative(store.chunk_path(chunk.chunk_id)): record},
        }
    )


def set_session_start(store: ResultsDir, epoch: float):
    manifest = json.loads(store.manifest_path.read_text())
    manifest["sessions"][-1]["start_epoch"] = epoch
    store.write_manifest(manifest)


def test_status_reports_progress_and_eta(capsys, tmp_path, good):
    store = started_dir(tmp_path / "res", good)
    sweep = load_sweep(good)
    assert sweep.n_chunks() == 3
    now = time.time()
    set_session_start(store, now - 60)
    finish_chunk(store, sweep, sweep.chunks()[0], now - 30, diverged=1)
    code, out, err = segwalk(capsys, "status", tmp_path / "res")
    assert code == 0, err
    assert "chunks 1/3" in out and "trials 2/6" in out and "diverged 1" in out
    # No process holds the lock: a stopped run gets no ETA, only what its last session did.
    assert "interrupted" in out and "segwalk resume" in out
    assert "ETA" not in out and "last session: 1 chunks" in out and "2 chunks/min" in out, out
    code, out, _ = segwalk(capsys, "status", tmp_path / "res", "--json")
    info = json.loads(out)
    assert code == 0 and info["chunks_done"] == 1 and info["state"] == "interrupted" and info["eta_s"] is None
    code, _, err = segwalk(capsys, "status", tmp_path / "nothing")
    assert code == 2


def test_status_eta_of_a_bursty_running_session(capsys, tmp_path):
    """Chunks waiting for their case's Phaser finish together: the rate still counts the whole
    session (the issue's "5.14e+03 chunks/min, ETA 0s" at 4 of 12 chunks)."""
    path = tmp_path / "s.toml"
    path.write_text(GOOD.replace("trials = 3", "trials = 12"))
    store = started_dir(tmp_path / "res", path)
    sweep = load_sweep(path)
    assert sweep.n_chunks() == 12
    now = time.time()
    set_session_start(store, now - 120)
    for i, chunk in enumerate(sweep.chunks()[:4]):
        finish_chunk(store, sweep, chunk, now - 0.04 + 0.01 * i)  # four chunks within 30 ms
    store.lock()  # as a running process holds it
    try:
        code, out, _ = segwalk(capsys, "status", tmp_path / "res", "--json")
        info = json.loads(out)
        assert info["state"] == "running" and info["chunks_done"] == 4
        # 4 chunks in 120 s -> 2 chunks/min -> 8 chunks left take about 240 s.
        assert info["rate_chunks_per_s"] == pytest.approx(4 / 120, rel=0.05)
        assert 200 < info["eta_s"] < 260
        code, out, _ = segwalk(capsys, "status", tmp_path / "res")
        assert "running" in out and ("ETA 3m" in out or "ETA 4m" in out), out
    finally:
        store.unlock()


def test_status_names_a_damaged_chunk(capsys, tmp_path, good):
    store = started_dir(tmp_path / "res", good)
    sweep = load_sweep(good)
    for chunk in sweep.chunks():
        finish_chunk(store, sweep, chunk, time.time())
    path = store.chunk_path(1)
    size = path.stat().st_size
    with open(path, "r+b") as f:
        f.truncate(size // 2)
    code, out, _ = segwalk(capsys, "status", tmp_path / "res")
    assert code == 0
    assert "chunks 2/3" in out, out
    assert f"damaged: chunks/chunk_00001.parquet: truncated ({size // 2} of {size} bytes)" in out, out
    code, out, _ = segwalk(capsys, "status", tmp_path / "res", "--json")
    assert json.loads(out)["damaged"] == {"chunks/chunk_00001.parquet": f"truncated ({size // 2} of {size} bytes)"}
    store.sweep_copy.write_text("[sweep]\n")  # the sweep copy, cut short: restorable from the manifest
    code, out, _ = segwalk(capsys, "status", tmp_path / "res")
    assert "damaged: sweep.toml: truncated" in out, out


def test_a_closed_pipe_ends_quietly_with_141(good):
    """`segwalk validate ... | head`: the reader is gone before the first write (its end of the
    pipe closed before the process starts), so the write fails for certain."""
    import os
    import subprocess
    import sys

    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        res = subprocess.run(
            [sys.executable, "-m", "segwalk_mjx.cli", "validate", str(good)],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
        )
    finally:
        os.close(write_end)
    assert res.returncode == 141, res.stderr
    assert res.stderr == "", res.stderr  # no "internal error", no "Exception ignored" at exit


def test_stdout_holds_only_results(tmp_path, good):
    """In a fresh process (MJX not imported yet): no "Failed to import warp" anywhere, and
    stdout of status --json is JSON alone."""
    import subprocess
    import sys

    started_dir(tmp_path / "res", good)
    env = {**__import__("os").environ, "JAX_PLATFORMS": "cpu"}

    def run(*args):
        return subprocess.run(
            [sys.executable, "-m", "segwalk_mjx.cli", *map(str, args)], capture_output=True, text=True, env=env
        )

    st = run("status", tmp_path / "res", "--json")
    assert st.returncode == 0, st.stderr
    assert json.loads(st.stdout)["name"] == "cli"
    val = run("validate", good)
    assert val.returncode == 0 and val.stdout.startswith("sweep 'cli'"), val.stdout
    for res in (st, val):
        assert "warp" not in res.stdout + res.stderr


def test_sweep_file_not_utf8(capsys, tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes('[sweep]\nname = "caf\u00e9"\n'.encode("latin-1"))
    for cmd in (["validate", path], ["run", path, "--out", tmp_path / "out"]):
        code, out, err = segwalk(capsys, *cmd)
        assert code == 2 and out == ""
        assert err.count("\n") == 1 and "not UTF-8" in err and str(path) in err, err
    assert not (tmp_path / "out").exists()


def test_model_writes_loadable_xml(capsys, tmp_path):
    import mujoco

    out = tmp_path / "robot.xml"
    code, stdout, err = segwalk(capsys, "model", "--segments", 4, "--out", out)
    assert code == 0, err
    model = mujoco.MjModel.from_xml_path(str(out))
    assert model.nu == 12
    code, _, err = segwalk(capsys, "model", "--segments", 1, "--out", out)
    assert code == 2 and "--segments" in err
    code, _, err = segwalk(capsys, "model", "--segments", 3, "--out", tmp_path / "missing" / "x.xml")
    assert code == 2 and "--out" in err


def test_usage_errors_exit_2(capsys):
    assert segwalk(capsys)[0] == 2
    assert segwalk(capsys, "run", "x.toml")[0] == 2  # --out missing
    assert segwalk(capsys, "frobnicate")[0] == 2


def test_registration_table():
    names = [c.name for c in cli.COMMANDS]
    assert names[:5] == ["validate", "run", "resume", "status", "model"]
    extra = cli.Command("hello", "say hello", lambda p: None, lambda a: 0)
    cli.register(extra)
    try:
        assert cli.main(["hello"]) == 0
    finally:
        cli.COMMANDS.remove(extra)


def test_render_checks_its_arguments_before_simulating(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    cases = [
        (["--out", blocker / "video.mp4"], f"{blocker} is a file"),
        (
            ["--out", tmp_path / "a" / "b.gif", "--trial", -1],
            "--trial -1 outside allowed range: integers in [0, 4294967295]",
        ),
        (["--out", tmp_path / "v.gif", "--trial", 2**32], "--trial 4294967296 outside allowed range"),
        (["--out", tmp_path / "v.gif", "--width", 0], "--width=0 outside allowed range"),
        (["--out", tmp_path / "v.gif", "--seed", -3], "--seed -3 outside allowed range"),
        (["--out", tmp_path / "v.gif", "--segments", 1], "--segments 1 outside [2, 32]"),
        (["--out", tmp_path / "v.gif", "--seconds", 0], "--seconds 0.0 outside (0, 120]"),
        ([blocker, "--out", tmp_path / "v.gif"], "not a directory"),
    ]
    for args, message in cases:
        t = time.time()
        code, out, err = segwalk(capsys, "render", *args)
        assert code == 2 and out == "", (args, err)
        assert message in err and err.count("\n") == 1, (args, err)
        assert time.time() - t < 5  # nothing was simulated
    assert not (tmp_path / "a").exists() and not (tmp_path / "v.gif").exists()


def test_report_outside_a_results_dir_advises_no_resume(capsys, tmp_path, good):
    empty = tmp_path / "empty"
    empty.mkdir()
    afile = tmp_path / "file"
    afile.write_text("x")
    for target, message in ((empty, "not a segwalk results directory"), (afile, "is not a directory")):
        code, out, err = segwalk(capsys, "report", target)
        assert code == 2 and out == "" and message in err, err
        assert "resume" not in err and err.count("\n") == 1, err
    # An unfinished run: resume is the way on.
    started_dir(tmp_path / "res", good)
    code, _, err = segwalk(capsys, "report", tmp_path / "res")
    assert code == 2 and "not finished" in err and f"segwalk resume {tmp_path / 'res'}" in err, err


def _unprivileged(tmp_root: Path):
    """A prefix that runs a command where directory permissions apply (root ignores them)."""
    import os
    import shutil
    import subprocess

    if os.geteuid() != 0:
        return []
    prefix = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]
    if not shutil.which("setpriv") or subprocess.run([*prefix, "true"]).returncode != 0:
        pytest.skip("running as root without setpriv: directory permissions cannot be tested")
    return prefix


def test_resume_in_a_read_only_dir(tmp_path, good):
    import os
    import stat
    import subprocess
    import sys
    import tempfile

    # World-readable place: the unprivileged user must reach it (pytest's tmp dirs are 0700).
    root = Path(tempfile.mkdtemp(prefix="segwalk_ro_"))
    try:
        os.chmod(root, 0o755)
        sweep = root / "s.toml"
        sweep.write_text(GOOD)
        store = started_dir(root / "res", sweep)
        before = {p: p.stat().st_mtime_ns for p in store.path.rglob("*")}
        for p in [store.path, *store.path.rglob("*")]:
            mode = p.stat().st_mode
            os.chmod(
                p, (mode | stat.S_IRGRP | stat.S_IROTH | (stat.S_IXGRP | stat.S_IXOTH if p.is_dir() else 0)) & ~0o222
            )
        env = {**os.environ, "JAX_PLATFORMS": "cpu", "SEGWALK_CACHE_DIR": str(root / "cache"), "HOME": str(root)}
        res = subprocess.run(
            [*_unprivileged(root), sys.executable, "-m", "segwalk_mjx.cli", "resume", str(store.path)],
            capture_output=True,
            text=True,
            env=env,
            cwd=str(root),
        )
        assert res.returncode == 2, res.stderr
        assert res.stderr.count("\n") == 1 and "cannot write in results directory" in res.stderr, res.stderr
        assert "chmod" in res.stderr and "Traceback" not in res.stderr
        assert {p: p.stat().st_mtime_ns for p in store.path.rglob("*")} == before
    finally:
        for p in [root, *root.rglob("*")]:
            os.chmod(p, 0o755 if p.is_dir() else 0o644)
        import shutil

        shutil.rmtree(root)


def test_validate_prints_the_cost(capsys, good):
    code, out, err = segwalk(capsys, "validate", good)
    assert code == 0 and err == "", err
    # 2 cases x 3 trials, chunks of 2 (calibration blocks of 3 streamed): 3 chunks x 2 x 2000 steps.
    assert "cost: 1.2e+04 env-steps in 3 chunks" in out, out
    assert "on disk" in out
    assert "time on cpu" in out and "docs/bench/cpu" in out
    assert "time on gpu (NVIDIA H100" in out and "docs/bench/h100_3seg_rough_" in out
    code, out, _ = segwalk(capsys, "validate", good, "--device", "cpu")
    assert "time on cpu" in out and "time on gpu" not in out


def test_validate_warns_on_absurd_sizes(capsys, good):
    code, out, err = segwalk(capsys, "validate", good, "--trials", 10_000_000, "--chunk-size", 4)
    assert code == 0  # valid, but:
    assert "warning:" in err and "take ~" in err and ("days" in err or "years" in err), err
    assert "files" in err
    code, _, err = segwalk(capsys, "validate", good, "--chunk-size", 4096)
    assert code == 0 and "padding" in err, err


def test_run_on_complete_results_with_a_damaged_table(capsys, tmp_path, good):
    import pandas as pd

    from segwalk_mjx.sweep.store import atomic_write_parquet

    store = started_dir(tmp_path / "res", good)
    sweep = load_sweep(good)
    record = atomic_write_parquet(store.trials_path, pd.DataFrame(sweep.trial_table(range(sweep.n_trials))))
    manifest = json.loads(store.manifest_path.read_text())
    manifest.update(status="complete", results={"trials": sweep.n_trials, "table": record})
    store.write_manifest(manifest)
    code, _, err = segwalk(capsys, "run", good, "--out", store.path)
    assert code == 0 and "already holds the complete results" in err
    with open(store.trials_path, "r+b") as f:
        f.truncate(100)
    code, _, err = segwalk(capsys, "run", good, "--out", store.path)
    assert code == 2 and "trials.parquet is damaged (truncated (100 of" in err and "segwalk resume" in err, err
    code, out, _ = segwalk(capsys, "status", store.path)
    assert "complete but damaged" in out and "damaged: trials.parquet: truncated" in out, out


def _resume_runtime(capsys, monkeypatch, out, *options):
    """The Runtime `segwalk resume OUT OPTIONS` would configure (stopped right there)."""
    from segwalk_mjx.sweep import runtime

    seen = []

    def stop(runtime, log=None):
        seen.append(runtime)
        raise KeyboardInterrupt  # recorded as interrupted: the directory stays resumable

    monkeypatch.setattr(runtime, "configure_runtime", stop)
    code, _, err = segwalk(capsys, "resume", out, "--no-progress", *options)
    assert code == 130 and len(seen) == 1, err
    return seen[0]


def test_resume_keeps_the_recorded_runtime_unless_told_otherwise(capsys, monkeypatch, tmp_path, good):
    from segwalk_mjx.sweep.runtime import Runtime, runtime_record

    asked = Runtime(device=None, cache_dir=str(tmp_path / "cache"), devices="2", deterministic_cpu=False)
    info = {"platform": "cpu", "cache_dir": str(tmp_path / "cache"), "devices_used": 2}
    info["runtime_settings"] = runtime_record(asked, info)
    store = ResultsDir(tmp_path / "out")
    store.create()
    start_results_dir(load_sweep(good), store, sweep_text=good.read_text(), runtime_info=info)
    recorded = Runtime(device="cpu", cache_dir=str(tmp_path / "cache"), devices="2", deterministic_cpu=False)

    assert _resume_runtime(capsys, monkeypatch, store.path) == recorded
    # Each option given on the command line replaces only its own setting.
    assert _resume_runtime(capsys, monkeypatch, store.path, "--devices", "1") == Runtime(
        device="cpu", cache_dir=str(tmp_path / "cache"), devices="1", deterministic_cpu=False
    )
    assert _resume_runtime(capsys, monkeypatch, store.path, "--deterministic-cpu-math", "--no-cache") == Runtime(
        device="cpu", cache_dir=None, use_cache=False, devices="2", deterministic_cpu=True
    )
    assert _resume_runtime(capsys, monkeypatch, store.path, "--cache-dir", tmp_path / "other").cache_dir == str(
        tmp_path / "other"
    )
    manifest = store.read_manifest()
    assert [s["status"] for s in manifest["sessions"][1:]] == ["interrupted"] * 4


def test_resume_of_an_older_manifest_reads_its_runtime_entries(capsys, monkeypatch, tmp_path, good):
    """Manifests written before sessions recorded their settings: device, cache, CPU math, devices."""
    from segwalk_mjx.sweep.runtime import Runtime

    store = ResultsDir(tmp_path / "out")
    store.create()
    info = {"platform": "cuda", "cache_dir": None, "devices_used": 4}
    start_results_dir(load_sweep(good), store, sweep_text=good.read_text(), runtime_info=info, deterministic_cpu=False)
    assert _resume_runtime(capsys, monkeypatch, store.path) == Runtime(
        device="gpu", cache_dir=None, use_cache=False, devices="4", deterministic_cpu=False
    )
    assert _resume_runtime(capsys, monkeypatch, store.path, "--device", "cpu").device == "cpu"

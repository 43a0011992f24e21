"""``segwalk run/resume --ray`` on a local Ray cluster: a head without CPUs and two worker nodes
of one CPU each, all on 127.0.0.1, started with ``ray start`` and stopped by killing exactly the
processes of that cluster (``ray stop`` would stop every Ray instance on the machine).

The sweep: 2 terrains x 4 trials of 2 s, Phasers from the first 2 trials of each case. Chunk size
2 has each calibration block in one chunk (its worker fits the Phaser); chunk size 1 spreads the
blocks over two chunks (the driver fits them from the chunks' observations). Each Ray table is
compared exactly with the single-process table of the same sweep and chunk size.

Without Ray installed only the missing-Ray message is tested; the rest is skipped with a reason.
"""

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import pytest

from segwalk_mjx import cli

SWEEP = """
[sweep]
name = "ray-test"
seed = 3
trials = 4
chunk_size = 2
duration_s = 2.0
[robot]
segments = 3
[sim]
obs_every = 20
[terrain]
kinds = ["flat", "rough"]
[params]
delta_phi = {uniform = [0.4, 0.7]}
[metrics]
calibration_trials = 2
transient_s = 0.5
[output]
timeseries_trials = 1
"""
N_TRIALS = 8


def test_without_ray_the_flag_says_how_to_install(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    (tmp_path / "s.toml").write_text(SWEEP)
    code = cli.main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out"), "--ray", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err == ['segwalk: error: --ray: Ray is not installed; pip install "segwalk_mjx[ray]"']
    assert not (tmp_path / "out").exists()


def test_ray_flag_rejects_an_empty_address(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(SWEEP)
    code = cli.main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out"), "--ray="])
    assert code == 2 and "--ray: empty address" in capsys.readouterr().err


def test_ray_flag_names_an_address_nothing_answers_at(tmp_path, capsys):
    pytest.importorskip("ray", reason='Ray is not installed (pip install "segwalk_mjx[ray]")')
    (tmp_path / "s.toml").write_text(SWEEP)
    address = f"127.0.0.1:{_free_port()}"
    code = cli.main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out"), "--ray", address])
    assert code == 2 and f"--ray {address}: no Ray head answers there" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


# ---- a local cluster ------------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _processes() -> dict[int, tuple[int, str]]:
    """pid -> (parent pid, command line) of every process (Linux /proc)."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError, ValueError):
            continue
        out[int(entry)] = (ppid, cmd)
    return out


class LocalCluster:
    def __init__(self, env: dict):
        self.ray = shutil.which("ray", path=os.path.dirname(sys.executable)) or shutil.which("ray")
        # Short: Ray's unix socket paths live under it (108-byte limit).
        self.temp_dir = tempfile.mkdtemp(prefix="sgr", dir="/tmp")
        self.port = _free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.env = env
        # A small object store per node: three nodes on one CI machine must not claim its memory.
        common = ["--node-ip-address", "127.0.0.1", "--disable-usage-stats", "--object-store-memory", 200_000_000]
        self._start(
            "--head", "--port", self.port, "--num-cpus", 0, "--temp-dir", self.temp_dir, "--include-dashboard",
            "false", "--dashboard-port", _free_port(), "--ray-client-server-port", _free_port(), *common,
        )  # fmt: skip
        for _ in range(2):
            self._start("--address", self.address, "--num-cpus", 1, *common)

    def _start(self, *args):
        res = subprocess.run(
            [self.ray, "start", *map(str, args)], env=self.env, capture_output=True, text=True, timeout=180
        )
        if res.returncode != 0:
            self.stop()
            tail = res.stdout[-2000:] + res.stderr[-2000:]
            raise RuntimeError(f"ray start {' '.join(map(str, args))} failed:\n{tail}")

    def pids(self) -> list[int]:
        """This cluster's processes: those naming its temp dir or port, and their descendants."""
        procs = _processes()
        mine = {p for p, (_, cmd) in procs.items() if self.temp_dir in cmd or f":{self.port}" in cmd}
        grown = True
        while grown:
            more = {p for p, (ppid, _) in procs.items() if ppid in mine} - mine
            mine |= more
            grown = bool(more)
        return sorted(mine - {os.getpid()})

    def chunk_workers_running(self) -> list[int]:
        procs = _processes()
        return [p for p in self.pids() if procs.get(p, (0, ""))[1].startswith("ray::ChunkWorker.run_chunk")]

    def stop(self):
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for pid in self.pids():
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.time() + 10
            while self.pids() and time.time() < deadline:
                time.sleep(0.2)
        shutil.rmtree(self.temp_dir, ignore_errors=True)


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    e = dict(os.environ)
    e["JAX_PLATFORMS"] = "cpu"
    e["SEGWALK_CACHE_DIR"] = os.environ.get("SEGWALK_TEST_CACHE_DIR") or str(tmp_path_factory.mktemp("jax_cache"))
    e.pop("XLA_FLAGS", None)
    e.pop("RAY_ADDRESS", None)
    e["RAY_USAGE_STATS_ENABLED"] = "0"
    # Ray >= 2.5x turns token authentication on by default: the test cluster, its workers and
    # segwalk's driver share one token, made here and never written to ~/.ray.
    e["RAY_AUTH_TOKEN"] = secrets.token_hex(32)
    return e


@pytest.fixture(scope="module")
def cluster(env):
    pytest.importorskip("ray", reason='Ray is not installed (pip install "segwalk_mjx[ray]")')
    c = LocalCluster(env)  # the workers inherit env: CPU JAX, the shared compilation cache
    yield c
    c.stop()


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("ray")
    (d / "sweep.toml").write_text(SWEEP)
    return d


def segwalk(env, *args, timeout=600):
    cmd = [sys.executable, "-m", "segwalk_mjx.cli", *map(str, args)]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


def start_segwalk(env, *args):
    cmd = [sys.executable, "-m", "segwalk_mjx.cli", *map(str, args)]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def table(out: Path) -> pd.DataFrame:
    return pd.read_parquet(out / "trials.parquet")


def ledger(out: Path) -> list[dict]:
    path = out / "ledger.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []


@pytest.fixture(scope="module")
def local_table(env, workdir, cluster):
    """The single-process table at each chunk size (runs first: it also fills the compilation cache)."""
    tables = {}

    def get(chunk_size: int) -> pd.DataFrame:
        if chunk_size not in tables:
            out = workdir / f"local{chunk_size}"
            res = segwalk(env, "run", workdir / "sweep.toml", "--out", out, "--chunk-size", chunk_size, "--no-progress")
            assert res.returncode == 0, res.stderr
            tables[chunk_size] = table(out)
        return tables[chunk_size]

    return get


def test_worker_killed_mid_chunk_gives_the_local_table(env, workdir, cluster, local_table):
    expected = local_table(2)
    out = workdir / "ray2"
    proc = start_segwalk(env, "run", workdir / "sweep.toml", "--out", out, "--ray", cluster.address, "--no-progress")
    killed = None
    deadline = time.time() + 300
    while killed is None and proc.poll() is None and time.time() < deadline:
        running = cluster.chunk_workers_running()
        if running:
            killed = running[0]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.1)
    _, err = proc.communicate(timeout=600)
    assert killed is not None, "no worker was seen running a chunk"
    assert proc.returncode == 0, err
    assert not Path(f"/proc/{killed}").exists()
    # The killed chunk was run again, and every chunk recorded once.
    assert sorted(e["chunk"] for e in ledger(out)) == [0, 1, 2, 3]
    pd.testing.assert_frame_equal(table(out), expected, check_exact=True)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["runtime"]["ray"] == cluster.address
    session = manifest["sessions"][-1]
    assert session["ray"]["resource"] == "CPU" and len(session["ray"]["workers"]) == 2
    assert manifest["results_depend_on"]["platform"] == "cpu"
    status = segwalk(env, "status", out)
    assert status.returncode == 0 and "complete" in status.stdout and "chunks 4/4" in status.stdout


def test_resume_with_ray_after_the_driver_was_killed(env, workdir, cluster, local_table):
    expected = local_table(1)
    out = workdir / "ray1"
    args = ["run", workdir / "sweep.toml", "--out", out, "--chunk-size", 1, "--ray", cluster.address, "--no-progress"]
    proc = start_segwalk(env, *args)
    deadline = time.time() + 300
    while not ledger(out) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.kill()  # SIGKILL: nothing of the driver gets to clean up
    proc.communicate(timeout=60)
    done = len(ledger(out))
    assert 1 <= done < N_TRIALS
    status = segwalk(env, "status", out)
    assert "interrupted" in status.stdout, status.stdout
    res = segwalk(env, "resume", out, "--ray", cluster.address, "--no-progress")
    assert res.returncode == 0, res.stderr
    assert sorted(e["chunk"] for e in ledger(out)) == list(range(N_TRIALS))
    pd.testing.assert_frame_equal(table(out), expected, check_exact=True)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete" and len(manifest["sessions"]) == 2
    assert all(s.get("ray", {}).get("address") == cluster.address for s in manifest["sessions"])

    # A lost Phaser: a plain resume keeps the run's cluster and re-runs its calibration chunks there.
    (out / "phasers" / "case_000001.npz").unlink()
    res = segwalk(env, "resume", out, "--no-progress")
    assert res.returncode == 0, res.stderr
    assert f"resuming on --ray {cluster.address}" in res.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert len(manifest["sessions"]) == 3 and manifest["sessions"][-1]["ray"]["address"] == cluster.address
    rerun = [e["chunk"] for e in ledger(out) if e["session"] == 2]
    rerun_trials = sorted(pd.concat(pd.read_parquet(out / "chunks" / f"chunk_{c:05d}.parquet") for c in rerun).trial_id)
    assert rerun_trials == [4, 5]  # case 1's calibration trials, one per chunk
    pd.testing.assert_frame_equal(table(out), expected, check_exact=True)

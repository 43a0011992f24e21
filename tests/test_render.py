"""`segwalk render` re-simulates a trial and writes a playable video (CPU: OSMesa).

The re-simulation of a stored trial needs no OpenGL (``--trajectory-out``): it is compared with
the time series the sweep saved, on a sweep whose ``[sim]`` and ``[physics]`` are not the
defaults. The video tests skip, with the reason, where no offscreen OpenGL exists.
"""

import ctypes.util
import os
import subprocess
import sys

import numpy as np
import pytest

SWEEP = """
[sweep]
name = "render-replay"
seed = 21
trials = 3
chunk_size = 3
duration_s = 1.5
[robot]
segments = 2
[sim]
obs_every = 10
heading_spread = 0.4
[physics]
iterations = 4
ls_iterations = 8
friction = 0.8
[terrain]
kinds = ["rough"]
[params]
delta_phi = {uniform = [0.4, 0.7]}
[metrics]
transient_s = 0.2
[output]
timeseries_trials = 3
"""


def _gl_available() -> str | None:
    """None when an offscreen GL backend can be used, else the reason to skip."""
    backend = os.environ.get("MUJOCO_GL", "osmesa" if not os.environ.get("DISPLAY") else "glfw")
    if backend == "osmesa" and ctypes.util.find_library("OSMesa") is None:
        return "no OSMesa library (apt-get install libosmesa6) and no MUJOCO_GL=egl: cannot render offscreen"
    return None


@pytest.mark.skipif(_gl_available() is not None, reason=str(_gl_available()))
def test_render_writes_a_playable_video(tmp_path):
    import imageio.v2 as imageio

    out = tmp_path / "walk.mp4"
    cmd = [
        sys.executable,
        "-m",
        "segwalk_mjx.cli",
        "render",
        "--segments",
        "2",
        "--terrain",
        "stairs",
        "--seconds",
        "2",
        "--width",
        "160",
        "--height",
        "120",
        "--out",
        str(out),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert out.stat().st_size > 5_000
    frames = imageio.mimread(out, memtest=False)
    assert len(frames) == 50 and frames[0].shape == (120, 160, 3)
    # the robot moves: first and last frames differ
    assert abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1.0


def test_render_rejects_bad_output_name(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "segwalk_mjx.cli", "render", "--out", str(tmp_path / "x.avi")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2 and "--out" in res.stderr and ".mp4 or .gif" in res.stderr


def _segwalk(env, *args):
    cmd = [sys.executable, "-m", "segwalk_mjx.cli", *map(str, args)]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)


@pytest.mark.slow  # a sweep and a re-simulation in subprocesses
def test_render_resimulates_the_stored_trial_exactly(tmp_path):
    """Its [sim] (obs_every, heading spread), [physics], parameters, terrain and the recorded CPU
    math: the re-simulated trajectory is the saved one, sample for sample."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "SEGWALK_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("XLA_FLAGS", None)  # render must apply the run's recorded flags itself
    (tmp_path / "sweep.toml").write_text(SWEEP)
    out = tmp_path / "results"
    res = _segwalk(env, "run", tmp_path / "sweep.toml", "--out", out, "--no-progress")
    assert res.returncode == 0, res.stderr
    trial = 2
    traj = tmp_path / "trial.npz"
    res = _segwalk(env, "render", out, "--trial", trial, "--seconds", 100, "--trajectory-out", traj)
    assert res.returncode == 0, res.stderr
    assert f"wrote {traj}: trial {trial}, 75 samples" in res.stdout  # 1.5 s every 10 steps of 2 ms
    with np.load(out / "timeseries" / f"trial_{trial:06d}.npz") as saved, np.load(traj) as again:
        assert int(again["trial_id"]) == trial and again["qpos"].ndim == 2
        assert np.array_equal(saved["time"], again["time"])
        for key in ("seg_pos", "seg_zaxis", "foot_pos", "yaw", "roll", "ground_z"):
            np.testing.assert_allclose(again[key], saved[key], rtol=0, atol=1e-6, err_msg=key)
        for key in ("contact", "yaw_code", "leg_code", "diverged_series"):
            assert np.array_equal(again[key], saved[key]), key
        assert float(saved["param_delta_phi"]) != 0.5  # a drawn parameter, not the default

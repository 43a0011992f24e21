"""`segwalk render` re-simulates a trial and writes a playable video (CPU: OSMesa)."""

import ctypes.util
import os
import subprocess
import sys

import pytest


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

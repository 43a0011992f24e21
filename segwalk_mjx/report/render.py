"""Render a simulated trial offscreen to GIF or MP4.

A trial of a results directory is re-simulated by ``segwalk_mjx.sweep.replay`` with the sweep's
settings, the recorded runtime and the same sub-batch program (qpos recorded), so the video
shows the trial of the results table (``tests/test_render.py`` compares the trajectory with the
saved time series). ``simulate_for_video`` runs a trial from a robot length, terrain and seed
alone. Frames come from MuJoCo's renderer with the model's ``follow`` camera (tracks the
middle segment) over the trial's own terrain, one frame per observation sample.

Offscreen OpenGL: MUJOCO_GL=egl where there is a GPU; on CPU-only machines MUJOCO_GL=osmesa with
Debian/Ubuntu's ``libosmesa6`` (``apt-get install libosmesa6``). Set before importing mujoco;
``ensure_gl_backend`` picks osmesa when nothing is set and no display exists.
"""

from __future__ import annotations

import pathlib

from segwalk_mjx import ensure_gl_backend

ensure_gl_backend()  # mujoco reads MUJOCO_GL when it is first imported


def simulate_for_video(
    n_segments: int,
    terrain_name: str,
    seed: int,
    trial_id: int,
    seconds: float,
    params=None,
    physics=None,
    obs_every: int = 20,
):
    """Run one trial with qpos recorded. Returns (simulator, obs dict of that trial, heights)."""
    import numpy as np

    from segwalk_mjx.control.params import ControllerParams
    from segwalk_mjx.model.builder import PhysicsConfig, RobotConfig
    from segwalk_mjx.sim.rollout import SimConfig, trial_keys
    from segwalk_mjx.sim.simulator import Simulator
    from segwalk_mjx.terrain.kinds import TERRAIN_CODES

    robot = RobotConfig(n_segments, physics=physics or PhysicsConfig())
    sim = Simulator(SimConfig(robot=robot, duration=seconds, obs_every=obs_every, record_qpos=True))
    keys = trial_keys(seed, np.array([trial_id]))
    codes = np.array([TERRAIN_CODES[terrain_name]])
    params = params or ControllerParams()
    out = sim.rollout(keys, params, codes)
    heights = np.asarray(sim.terrain(keys, codes, params))[0]
    obs = {k: (v[0] if k != "time" else v) for k, v in out.items()}
    return sim, obs, heights


def render_frames(sim, qpos_series, heights, width=480, height=360):
    """RGB frames (T, H, W, 3) uint8 of the recorded qpos over the trial's terrain."""
    ensure_gl_backend()
    import mujoco
    import numpy as np

    from segwalk_mjx.terrain.generators import to_hfield_data

    m = sim.mj_model
    m.hfield_data[:] = np.asarray(to_hfield_data(heights, sim.cfg.robot.grid))
    d = mujoco.MjData(m)
    frames = []
    with mujoco.Renderer(m, height, width) as renderer:
        for q in qpos_series:
            d.qpos[:] = q
            mujoco.mj_forward(m, d)
            renderer.update_scene(d, camera="follow")
            frames.append(renderer.render().copy())
    return np.stack(frames)


def write_video(frames, path, fps: float):
    """Write frames to ``path`` (.gif or .mp4)."""
    import imageio.v2 as imageio

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, list(frames), duration=1.0 / fps, loop=0)
    elif path.suffix.lower() == ".mp4":
        imageio.mimsave(path, list(frames), fps=fps, codec="libx264", quality=6, macro_block_size=8)
    else:
        raise ValueError(f"--out {path}: video must end in .gif or .mp4")
    return path

"""Re-simulate one trial from its seed and render it offscreen to GIF or MP4.

The trial is re-run through the same compiled rollout as a sweep (batch of one, qpos recorded),
so the video shows exactly the trial in the results table. Frames come from MuJoCo's renderer
with the model's ``follow`` camera (tracks the middle segment) over the trial's own terrain.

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
    from segwalk_mjx.sim.rollout import SimConfig, Simulator, trial_keys
    from segwalk_mjx.terrain.kinds import TERRAIN_CODES

    robot = RobotConfig(n_segments, physics=physics or PhysicsConfig())
    sim = Simulator(SimConfig(robot=robot, duration=seconds, obs_every=obs_every, record_qpos=True))
    keys = trial_keys(seed, np.array([trial_id]))
    codes = np.array([TERRAIN_CODES[terrain_name]])
    params = params or ControllerParams()
    out = sim.rollout(keys, params, codes)
    heights = np.asarray(sim.terrain(keys, codes, params.rough_z_scale, params.rough_corr_length))[0]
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


def render_trial(
    n_segments,
    terrain_name,
    seed,
    trial_id,
    seconds,
    out,
    params=None,
    physics=None,
    width=480,
    height=360,
    fps=25.0,
    frame_every=1,
):
    """Simulate and render one trial; returns the written path."""
    sim, obs, heights = simulate_for_video(n_segments, terrain_name, seed, trial_id, seconds, params, physics)
    frames = render_frames(sim, obs["qpos"][::frame_every], heights, width, height)
    return write_video(frames, out, fps / frame_every)

"""Trials that walk off the heightfield: where they left it, and their record up to there.

The terrain is a finite grid (``terrain.grid.TerrainGrid``: x from -1.5 to 9.5 m, y within
+-3 m). Past its edge there is no ground, so a robot that wanders off falls without end until
its speed trips the divergence test: on the GPU, all 16 'diverged' hexapod stair trials of
``docs/results/paper_gpu_3seg/`` had walked off the grid late in their 70 s (one after crossing
the stairs, at y = -3 m; two past x = 9.5 m and x = -1.5 m). That is the grid's limit, not the
robot's or the physics', so the engine ends such a trial where it left the terrain:
:func:`leave_samples` finds the first sample with a foot able to reach past the edge, and the
trial's statistics, fall test, progress and traversal are taken on the samples before it
(``runner._Run.summarize``). The rows say so (``left_terrain``, ``left_terrain_s``).
"""

from __future__ import annotations

import numpy as np

from segwalk_mjx.model import dims

# A foot can reach past the edge once the segment origin is within hip half-width + leg + foot
# radius of it (0.146 m): from there on the trial no longer stands on the terrain as drawn.
EDGE_MARGIN = dims.HIP_HALF_WIDTH + dims.LEG_LENGTH + dims.FOOT_RADIUS  # m


def leave_samples(seg_pos: np.ndarray, grid, margin: float = EDGE_MARGIN) -> np.ndarray:
    """First sample at which some segment origin is within ``margin`` of the grid's edge.

    Args:
        seg_pos: (B, T, N, 3) segment origins (m), world frame; non-finite samples (a diverged
            trial's) never count as outside.
        grid: the ``TerrainGrid`` the trials ran on.
        margin: m, distance from the edge that counts as off the terrain.

    Returns:
        (B,) int64 sample index, -1 for trials that stayed on the terrain.
    """
    x, y = seg_pos[..., 0], seg_pos[..., 1]
    with np.errstate(invalid="ignore"):
        out = (x < grid.x_min + margin) | (x > grid.x_max - margin) | (np.abs(y) > grid.y_half - margin)
    out = np.any(out & np.isfinite(x) & np.isfinite(y), axis=-1)  # (B, T)
    return np.where(out.any(axis=1), np.argmax(out, axis=1), -1).astype(np.int64)


def walk_offs(obs: dict, grid) -> np.ndarray:
    """(B,) sample at which each trial of a batched rollout dict left the terrain, -1 if it did
    not, or if its physics diverged first (it stays a diverged trial)."""
    leave = leave_samples(np.asarray(obs["seg_pos"]), grid)
    series = np.asarray(obs["diverged_series"], bool)  # (B, T)
    first_divergence = np.where(series.any(axis=1), np.argmax(series, axis=1), series.shape[1])
    return np.where(first_divergence < leave, -1, leave)


def truncate_obs(obs: dict, stop: int) -> dict:
    """A one-trial or batched rollout dict cut to its first ``stop`` samples (``time`` too).

    Arrays whose second axis (batched) or first axis (``time``) is the sample axis are cut;
    per-trial scalars (``diverged``, ``diverged_step``) are kept as they are."""
    samples = np.shape(obs["time"])[-1]
    out = {}
    for key, value in obs.items():
        array = np.asarray(value)
        if key == "time":
            out[key] = array[..., :stop]
        elif array.ndim >= 2 and array.shape[1] == samples:
            out[key] = array[:, :stop]
        else:
            out[key] = value
    return out


def leave_mask(one_trial_obs: dict, grid) -> np.ndarray:
    """(T,) bool of one trial's rollout dict: True from the sample it left the terrain on."""
    pos = np.asarray(one_trial_obs["seg_pos"])[None]
    first = int(leave_samples(pos, grid)[0])
    mask = np.zeros(pos.shape[1], bool)
    if first >= 0:
        mask[first:] = True
    return mask

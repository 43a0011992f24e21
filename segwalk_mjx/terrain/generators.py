"""Terrain generators: pure functions of a JAX key, heights on the one fixed grid.

Every generator returns heights (m) of shape (nrow, ncol) (rows along y, columns along x, the
MuJoCo hfield layout) and is deterministic per key. ``to_hfield_data`` turns heights into the
flat [0, 1] ``hfield_data`` row a trial's model carries.

Terrains (paper, "Experimental Setup"):
- FLOATING: gravity 0 and the robot lifted clear of the (flat) ground: fictive locomotion.
- FLAT: all zeros.
- ROUGH: a Gaussian-process sample with squared-exponential covariance of correlation length
  ``corr_length`` (default one segment spacing, 0.2 m), rescaled so that its lowest point is 0 and
  its highest is ``z_scale`` (m, peak-to-peak). The paper's "z-scale = 0.3" read as MuJoCo's
  hfield elevation size (a [0, 1] GP sample times 0.3 m) gives 0.3 m peak-to-peak, height
  std about 5 cm with slopes about 14 degrees, which is 2.2 times the robot's standing height:
  on it our hexapod turns over (``python scripts/cpu_reference_experiments.py roughness``, CPU
  MuJoCo with the reference controller, 8 trials each: 0.3 m 8/8 fell, 0.2 m 5/8, 0.1 m 5/8,
  0.05 m 1/8). The default is 0.1 m (std about 1.7 cm); ``rough_z_scale`` is a per-trial
  parameter and ``sweeps/roughness.toml`` sweeps it up to the literal 0.3 m.
- HILL: z = h (1 - ((x - xc) / w)^2) on |x - xc| < w, so the slope runs linearly from
  +atan(max_slope) to -atan(max_slope) (13.3 degrees), with h = w tan(13.3 deg) / 2.
- STAIRS: 10 steps up, a landing of one tread, 10 steps down; tread 0.2 m, riser 0.04 m.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from segwalk_mjx.model.dims import SEGMENT_SPACING
from segwalk_mjx.terrain.grid import DEFAULT_GRID, TerrainGrid

FLOATING, FLAT, ROUGH, HILL, STAIRS = 0, 1, 2, 3, 4
TERRAIN_NAMES = ("floating", "flat", "rough", "hill", "stairs")
TERRAIN_CODES = {name: code for code, name in enumerate(TERRAIN_NAMES)}

ROUGH_Z_SCALE = 0.1  # m, peak-to-peak height of rough terrain (see module docstring)
PAPER_LITERAL_ROUGH_Z_SCALE = 0.3  # m, the paper's z-scale read literally
ROUGH_CORR_LENGTH = SEGMENT_SPACING  # m, GP correlation length ("frequency ~ segment length")
HILL_MAX_SLOPE_DEG = 13.3  # degrees (paper)
HILL_HALF_WIDTH = 2.0  # m
STAIR_TREAD = 0.2  # m (paper)
STAIR_RISER = 0.04  # m (paper)
STAIR_COUNT = 10  # up, then the same number down (paper)


def _mesh(grid: TerrainGrid):
    x = jnp.asarray(grid.xs(), jnp.float32)[None, :]
    y = jnp.asarray(grid.ys(), jnp.float32)[:, None]
    return jnp.broadcast_to(x, (grid.nrow, grid.ncol)), jnp.broadcast_to(y, (grid.nrow, grid.ncol))


def flat(key: jax.Array, grid: TerrainGrid = DEFAULT_GRID) -> jax.Array:
    """Zero heights (m), shape (nrow, ncol). ``key`` unused (uniform signature)."""
    del key
    return jnp.zeros((grid.nrow, grid.ncol), jnp.float32)


def rough(
    key: jax.Array,
    grid: TerrainGrid = DEFAULT_GRID,
    z_scale: float = ROUGH_Z_SCALE,
    corr_length: float = ROUGH_CORR_LENGTH,
) -> jax.Array:
    """Gaussian-process heights (m), shape (nrow, ncol), min 0 and max ``z_scale``.

    Sampled by spectral filtering of white noise: a squared-exponential covariance
    exp(-r^2 / (2 l^2)) has spectral density proportional to exp(-2 pi^2 l^2 |f|^2), so the noise's
    Fourier transform is multiplied by its square root exp(-pi^2 l^2 |f|^2). The grid is treated
    as periodic; the field is a stationary GP up to that wrap.
    """
    noise = jax.random.normal(key, (grid.nrow, grid.ncol), jnp.float32)
    fy = jnp.fft.fftfreq(grid.nrow, d=grid.cell)[:, None]
    fx = jnp.fft.fftfreq(grid.ncol, d=grid.cell)[None, :]
    filt = jnp.exp(-(math.pi**2) * corr_length**2 * (fx**2 + fy**2))
    field = jnp.real(jnp.fft.ifft2(jnp.fft.fft2(noise) * filt))
    lo, hi = field.min(), field.max()
    return (field - lo) / (hi - lo) * z_scale


def hill(key: jax.Array, grid: TerrainGrid = DEFAULT_GRID, max_slope_deg: float = HILL_MAX_SLOPE_DEG) -> jax.Array:
    """Quadratic hill heights (m), shape (nrow, ncol); its centre is drawn in [2.6, 3.4] m."""
    x, _ = _mesh(grid)
    center = 3.0 + jax.random.uniform(key, (), minval=-0.4, maxval=0.4)
    w = HILL_HALF_WIDTH
    peak = w * math.tan(math.radians(max_slope_deg)) / 2.0
    u = (x - center) / w
    return jnp.where(jnp.abs(u) < 1.0, peak * (1.0 - u**2), 0.0).astype(jnp.float32)


def stairs(key: jax.Array, grid: TerrainGrid = DEFAULT_GRID) -> jax.Array:
    """Stair heights (m), shape (nrow, ncol); the first riser is drawn in [0.6, 1.0] m."""
    x, _ = _mesh(grid)
    start = 0.6 + jax.random.uniform(key, (), minval=0.0, maxval=0.4)
    k = jnp.floor((x - start) / STAIR_TREAD)  # tread index, 0 = first raised tread
    up = jnp.clip(k + 1, 0, STAIR_COUNT)
    down = jnp.clip(2 * STAIR_COUNT - k, 0, STAIR_COUNT)  # tread STAIR_COUNT is the landing
    steps = jnp.where(x < start, 0.0, jnp.minimum(up, down))
    return (steps * STAIR_RISER).astype(jnp.float32)


def terrain_heights(key: jax.Array, code, grid: TerrainGrid = DEFAULT_GRID, rough_z_scale=ROUGH_Z_SCALE) -> jax.Array:
    """Heights (m), shape (nrow, ncol), of terrain ``code`` (traced int is fine: all kinds are
    generated and one is selected, so a batch may mix kinds in one compiled call).
    ``rough_z_scale`` (m, may be traced) sets the rough terrain's peak-to-peak height."""
    kinds = [flat(key, grid), flat(key, grid), rough(key, grid, rough_z_scale), hill(key, grid), stairs(key, grid)]
    return jnp.select([code == c for c in range(len(kinds))], kinds, kinds[0])


def to_hfield_data(heights: jax.Array, grid: TerrainGrid = DEFAULT_GRID) -> jax.Array:
    """Flat hfield data in [0, 1], shape (nrow * ncol,), for heights (m) of shape (nrow, ncol)."""
    return jnp.clip(heights / grid.z_max, 0.0, 1.0).reshape(-1).astype(jnp.float32)


def height_at(heights: jax.Array, x, y, grid: TerrainGrid = DEFAULT_GRID):
    """Bilinear height (m) of the grid ``heights`` (nrow, ncol) at world points x, y (m).

    Points off the grid take the height of its edge; non-finite points give an arbitrary height.
    """
    heights = jnp.asarray(heights)
    fx = jnp.clip((x - grid.x_min) / grid.cell, 0.0, grid.ncol - 1.000001)
    fy = jnp.clip((y + grid.y_half) / grid.cell, 0.0, grid.nrow - 1.000001)
    c0 = jnp.floor(fx).astype(jnp.int32)
    r0 = jnp.floor(fy).astype(jnp.int32)
    tx, ty = fx - c0, fy - r0
    h00 = heights[r0, c0]
    h01 = heights[r0, c0 + 1]
    h10 = heights[r0 + 1, c0]
    h11 = heights[r0 + 1, c0 + 1]
    return (1 - ty) * ((1 - tx) * h00 + tx * h01) + ty * ((1 - tx) * h10 + tx * h11)


def heights_numpy(key_seed: int, name: str, grid: TerrainGrid = DEFAULT_GRID) -> np.ndarray:
    """Convenience for CPU users: heights (m) of terrain ``name`` from an integer seed."""
    return np.asarray(terrain_heights(jax.random.key(key_seed), TERRAIN_CODES[name], grid))

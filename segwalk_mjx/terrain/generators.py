"""Terrain generators: pure functions of a JAX key, heights on the one fixed grid.

Every generator returns heights (m) of shape (nrow, ncol) (rows along y, columns along x, the
MuJoCo hfield layout) and is deterministic per key. ``to_hfield_data`` turns heights into the
flat [0, 1] ``hfield_data`` row a trial's model carries.

Terrains (paper, "Experimental Setup"):
- FLOATING: gravity 0 and the robot lifted clear of the (flat) ground: fictive locomotion.
- FLAT: all zeros.
- ROUGH: a Gaussian-process sample with squared-exponential covariance of correlation length
  ``rough_corr_length`` (per trial, default one segment spacing, 0.2 m), rescaled so that its
  lowest point is 0 and its highest is ``rough_z_scale`` (m, peak-to-peak, per trial).
  Our reading of the paper's "z-scale = 0.3, frequency about segment length": "frequency" is the
  GP's correlation length, one segment; "z-scale" is MuJoCo's hfield elevation size, so a
  [0, 1] GP sample times 0.3 m, i.e. 0.3 m peak-to-peak. Read that way the terrain is 2.2 times
  the hexapod's standing height and contradicts the paper's own account of it ("slightly higher
  variance", line 328; "a rigid and smooth 2.5 dimensional topography", line 389; T_rise and
  T_fall raised only for "extremely rough" ground, line 219):
  on it our old hexapod turned over 8 of 8 times (CPU MuJoCo, reference controller,
  ``python scripts/cpu_reference_experiments.py roughness``: 0.3 m 8/8 fell, 0.2 m 5/8, 0.1 m
  5/8, 0.05 m 1/8). We adopt the relative reading: the amplitude is a fraction of the 0.3 scale
  that keeps the terrain below the body, default 0.1 m (std about 1.7 cm); both knobs are swept
  (``sweeps/roughness.toml`` up to the literal 0.3 m).
- HILL: "quadratic slopes ranging from -13.3 to 13.3 degrees" read as a smooth hill of four
  quadratic pieces: the slope rises linearly from 0 to +13.3 degrees, falls back to 0 at the top,
  on to -13.3 degrees and back to 0 at the far foot. No slope kinks (a single parabola has two,
  at its feet). The robot climbs it and comes down again.
- STAIRS: 10 steps up, a landing of one tread, 10 steps down; tread 0.2 m, riser 0.04 m.
Hill and stairs begin 0.5-0.7 m ahead (per trial); ``feature_end`` is where they are surely over,
the line a trial must cross to count as ``traversed``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from segwalk_mjx.model.dims import SEGMENT_SPACING, STAIR_RISER, STAIR_TREAD  # tread and riser: paper, line 298
from segwalk_mjx.terrain.grid import DEFAULT_GRID, TerrainGrid
from segwalk_mjx.terrain.kinds import (  # noqa: F401  (defined there, free of JAX; importable from here too)
    FLAT,
    FLOATING,
    HILL,
    HILL_LENGTH,
    HILL_MAX_SLOPE_DEG,
    HILL_START,
    ROUGH,
    ROUGH_Z_SCALE,
    STAIR_COUNT,
    STAIR_LENGTH,
    STAIR_START,
    STAIRS,
    START_SPREAD,
    TERRAIN_CODES,
    TERRAIN_NAMES,
    feature_end,
)

PAPER_LITERAL_ROUGH_Z_SCALE = 0.3  # m, the paper's z-scale read literally
ROUGH_CORR_LENGTH = SEGMENT_SPACING  # m, GP correlation length ("frequency ~ segment length")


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


def hill(key: jax.Array, grid: TerrainGrid = DEFAULT_GRID, max_slope_deg=HILL_MAX_SLOPE_DEG) -> jax.Array:
    """Smooth hill heights (m), shape (nrow, ncol), starting at a foot drawn in [HILL_START, +START_SPREAD] m.

    Four quadratic pieces with the slope running linearly 0 -> +max -> 0 (top) -> -max -> 0 over
    ``HILL_LENGTH``: no kinks, slopes from -13.3 to +13.3 degrees (paper), height
    HILL_LENGTH tan(13.3 deg) / 4. ``max_slope_deg`` (degrees) may be traced (a per-trial parameter).
    """
    x, _ = _mesh(grid)
    start = HILL_START + jax.random.uniform(key, (), minval=0.0, maxval=START_SPREAD)
    return hill_profile(x - start, max_slope_deg)


def hill_profile(u, max_slope_deg=HILL_MAX_SLOPE_DEG):
    """Hill height (m) at distance ``u`` (m) past its foot; 0 outside [0, HILL_LENGTH].

    ``max_slope_deg`` may be traced. The paper's slope takes the constant-slope arithmetic
    (partly in float64), so the default hill is bit for bit the one of the fixed-slope generator.
    """
    slope = jnp.asarray(max_slope_deg, jnp.float32)
    swept = _hill_pieces(u, jnp.tan(jnp.deg2rad(slope)))
    paper = _hill_pieces(u, math.tan(math.radians(HILL_MAX_SLOPE_DEG)))
    return jnp.where(slope == np.float32(HILL_MAX_SLOPE_DEG), paper, swept).astype(jnp.float32)


def _hill_pieces(u, m):
    """The four quadratic pieces for the steepest slope ``m`` (rise over run)."""
    q = HILL_LENGTH / 4.0  # length of each quadratic piece
    a = jnp.clip(u, 0.0, HILL_LENGTH)
    a = jnp.minimum(a, HILL_LENGTH - a)  # symmetric about the top
    rising = m * a**2 / (2 * q)  # slope grows linearly to m at a = q
    cresting = m * q / 2 + m * (a - q) - m * (a - q) ** 2 / (2 * q)  # slope falls back to 0 at the top
    return jnp.where(a < q, rising, cresting)


def hill_peak(max_slope_deg: float = HILL_MAX_SLOPE_DEG) -> float:
    """Height (m) of the hill top."""
    return HILL_LENGTH * math.tan(math.radians(max_slope_deg)) / 4.0


def stairs(key: jax.Array, grid: TerrainGrid = DEFAULT_GRID, riser=STAIR_RISER) -> jax.Array:
    """Stair heights (m), shape (nrow, ncol); the first riser is drawn in [STAIR_START, +START_SPREAD] m.

    ``riser`` (m, may be traced): the height of each of the STAIR_COUNT steps up and down."""
    x, _ = _mesh(grid)
    start = STAIR_START + jax.random.uniform(key, (), minval=0.0, maxval=START_SPREAD)
    k = jnp.floor((x - start) / STAIR_TREAD)  # tread index, 0 = first raised tread
    up = jnp.clip(k + 1, 0, STAIR_COUNT)
    down = jnp.clip(2 * STAIR_COUNT - k, 0, STAIR_COUNT)  # tread STAIR_COUNT is the landing
    steps = jnp.where(x < start, 0.0, jnp.minimum(up, down))
    return (steps * jnp.asarray(riser, jnp.float32)).astype(jnp.float32)


def terrain_heights(
    key: jax.Array,
    code,
    grid: TerrainGrid = DEFAULT_GRID,
    rough_z_scale=ROUGH_Z_SCALE,
    rough_corr_length=ROUGH_CORR_LENGTH,
    hill_slope_deg=HILL_MAX_SLOPE_DEG,
    stair_riser=STAIR_RISER,
) -> jax.Array:
    """Heights (m), shape (nrow, ncol), of terrain ``code`` (traced int is fine: all kinds are
    generated and one is selected, so a batch may mix kinds in one compiled call).
    ``rough_z_scale`` and ``rough_corr_length`` (m) set the rough terrain's peak-to-peak height
    and correlation length, ``hill_slope_deg`` the hill's steepest slope (degrees) and
    ``stair_riser`` (m) the step height; all may be traced (per-trial parameters)."""
    rough_heights = rough(key, grid, rough_z_scale, rough_corr_length)
    kinds = [
        flat(key, grid),
        flat(key, grid),
        rough_heights,
        hill(key, grid, hill_slope_deg),
        stairs(key, grid, stair_riser),
    ]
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


def mean_height_under(heights: jax.Array, x, y, grid: TerrainGrid = DEFAULT_GRID):
    """Mean terrain height (m) under the points x, y (m), over their last axis.

    The ground a body of several segments stands on: the height under the segments' centroid
    reads low for a long body over a convex profile (8 segments centred on the stairs' top read
    about 6 cm low, more than half their standing height, and the fall test took them for fallen).
    """
    return height_at(heights, x, y, grid).mean(axis=-1)


def heights_numpy(key_seed: int, name: str, grid: TerrainGrid = DEFAULT_GRID) -> np.ndarray:
    """Convenience for CPU users: heights (m) of terrain ``name`` from an integer seed."""
    return np.asarray(terrain_heights(jax.random.key(key_seed), TERRAIN_CODES[name], grid))

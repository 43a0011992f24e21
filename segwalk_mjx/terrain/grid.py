"""The one heightfield grid that every ground terrain is drawn on.

A single grid shape means a single compiled model for Flat, Rough, Hill and Stairs: per-trial
terrain is a batched ``hfield_data`` array and never recompiles (NOTES 3).

Resolution and cost: cells are 0.025 m, so a 0.2 m stair tread spans 8 cells and a riser is
one cell wide (the edge is resolved to 2.5 cm). MJX collides each sphere foot with the
prisms of a sub-grid of ceil(2 r / cell) + 1 = 2 cells per axis, i.e. 8 prisms per foot and
step, independent of the grid size; the grid size only costs memory: 441 x 241 float32 =
425 KB per trial (0.9 GB for 2,048 trials).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class TerrainGrid:
    """Static heightfield geometry (m). Robot starts near x = 0 and walks toward +x."""

    x_min: float = -1.5
    x_max: float = 9.5  # m, 60 s at 0.15 m/s from the start still ends on the grid
    y_half: float = 3.0  # m, room for heading drift (up to 1.1 m in 25 s, docs/MODEL.md)
    cell: float = 0.025
    z_max: float = 0.5  # MuJoCo hfield elevation size: height = data * z_max, data in [0, 1]
    base: float = 0.1  # depth of the hfield's solid base below z = 0

    @property
    def ncol(self) -> int:
        """Grid points along x."""
        return int(round((self.x_max - self.x_min) / self.cell)) + 1

    @property
    def nrow(self) -> int:
        """Grid points along y."""
        return int(round(2 * self.y_half / self.cell)) + 1

    @property
    def center_x(self) -> float:
        return 0.5 * (self.x_min + self.x_max)

    @property
    def half_x(self) -> float:
        return 0.5 * (self.x_max - self.x_min)

    def xs(self) -> np.ndarray:
        """x coordinate (m) of every grid column, shape (ncol,)."""
        return np.linspace(self.x_min, self.x_max, self.ncol)

    def ys(self) -> np.ndarray:
        """y coordinate (m) of every grid row, shape (nrow,)."""
        return np.linspace(-self.y_half, self.y_half, self.nrow)


DEFAULT_GRID = TerrainGrid()

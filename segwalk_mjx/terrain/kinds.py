"""The terrain kinds (names and integer codes) and where their features lie, free of JAX.

The generators themselves (``generators``) need JAX; the sweep schema, ``segwalk validate`` and
the results table need only these. Codes are stored per trial (``terrain_codes``): the order of
``TERRAIN_NAMES`` is part of the results format.
"""

from __future__ import annotations

import math

from segwalk_mjx.model.dims import STAIR_TREAD

FLOATING, FLAT, ROUGH, HILL, STAIRS = 0, 1, 2, 3, 4
TERRAIN_NAMES = ("floating", "flat", "rough", "hill", "stairs")
TERRAIN_CODES = {name: code for code, name in enumerate(TERRAIN_NAMES)}

ROUGH_Z_SCALE = 0.1  # m, default peak-to-peak height of rough terrain (see terrain.generators)

HILL_MAX_SLOPE_DEG = 13.3  # degrees (paper)
HILL_LENGTH = 2.4  # m, foot to foot: a 0.14 m hill, about 1.3 robot heights (reconstruction)
HILL_START = 0.5  # m, earliest hill foot: just ahead of the head's feet (head starts at x = 0.3)
STAIR_COUNT = 10  # up, then the same number down (paper)
STAIR_START = 0.5  # m, earliest first riser
START_SPREAD = STAIR_TREAD  # m, hill foot and first riser drawn uniformly in [start, start + one tread]
STAIR_LENGTH = (2 * STAIR_COUNT) * STAIR_TREAD  # m, first riser to the last (the top tread is a landing)


def feature_end(name: str) -> float:
    """Largest x (m) where terrain ``name``'s feature can end; past it the ground is flat again.

    Hill and stairs: their latest start plus their length. Other terrains have no feature (nan).
    """
    if name == "hill":
        return HILL_START + START_SPREAD + HILL_LENGTH
    if name == "stairs":
        return STAIR_START + START_SPREAD + STAIR_LENGTH
    return math.nan

"""Static stance margin of the built robot on a slope: the paper's "COM within the support polygon".

The robot stands on one alternating tripod (hexapod) or on every other leg (longer robots):
the stance legs at the operating stance roll, the lifted legs at phi_up, rigid legs, and the
yaw joints at a point of the stroke. Neighbouring segments yaw in opposite directions, so every
stance foot is swept the same way along the body: the support polygon translates by
r sin(psi) while the centre of mass stays put, and the worst moments are the stroke's ends.
On a slope of angle theta along the walking direction the centre of mass, projected along
gravity onto the ground plane, moves by H tan(theta) downhill (H its height above the feet).
The margin is the signed distance (m) of that projection from the polygon's nearest edge.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from segwalk_mjx.model import dims
from segwalk_mjx.model.builder import ModelIndex, RobotConfig, build_model


def _polygon_margin(point: np.ndarray, polygon: np.ndarray) -> float:
    """Signed distance (m) of 2-D ``point`` from the edges of convex ``polygon`` (K, 2); > 0 inside."""
    hull = _convex_hull(polygon)
    margins = []
    for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
        edge = b - a
        normal = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)  # inward for a CCW hull
        margins.append(float(np.dot(point - a, normal)))
    return min(margins)


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (monotone chain) of (K, 2) points."""
    pts = sorted(map(tuple, np.asarray(points, float)))

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def stance_margin(
    cfg: RobotConfig | None = None,
    slope_deg: float = dims.DESIGN_SLOPE_DEG,
    psi_max: float = 0.6,
    stance_roll: float = dims.OPERATING_STANCE_ROLL,
    lift_roll: float = dims.TABLE1_PHI_UP,
    n_phases: int = 25,
) -> dict:
    """Worst static stance margin (m) over a whole stance, both tripods, uphill and downhill.

    ``cfg`` defaults to the hexapod, ``RobotConfig(3)``.

    Returns dict: ``margin_m`` (worst), ``flat_margin_m`` (worst on level ground),
    ``com_height_m`` (H above the feet), ``yaw_at_worst_rad``.
    """
    cfg = cfg or RobotConfig(3)
    m = build_model(cfg)
    d = mujoco.MjData(m)
    idx = ModelIndex.from_model(m, cfg.n_segments)
    n = cfg.n_segments
    tan = math.tan(math.radians(slope_deg))
    worst, worst_flat, worst_yaw, height = math.inf, math.inf, 0.0, 0.0
    for tripod in (0, 1):
        # Segment i stands on leg (i + tripod) % 2 and lifts the other one.
        stance_leg = [(i + tripod) % 2 for i in range(n)]
        for psi in np.linspace(-psi_max, psi_max, n_phases):
            d.qpos[:] = m.qpos0
            for i in range(n):
                d.qpos[idx.yaw_qpos[i]] = psi * (-1) ** i
                for j in range(2):
                    d.qpos[idx.roll_qpos[i, j]] = stance_roll if j == stance_leg[i] else lift_roll
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            com = d.subtree_com[0]
            feet = np.array([d.geom_xpos[idx.foot_geom[i, stance_leg[i]]] for i in range(n)])
            ground = feet[:, 2].mean() - dims.FOOT_RADIUS
            h = com[2] - ground
            flat = _polygon_margin(com[:2], feet[:, :2])
            worst_flat = min(worst_flat, flat)
            for downhill in (1.0, -1.0):
                shifted = com[:2] + np.array([downhill * h * tan, 0.0])
                margin = _polygon_margin(shifted, feet[:, :2])
                if margin < worst:
                    worst, worst_yaw, height = margin, float(psi), float(h)
    return {"margin_m": worst, "flat_margin_m": worst_flat, "com_height_m": height, "yaw_at_worst_rad": worst_yaw}


__all__ = ["stance_margin"]

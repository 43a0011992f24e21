"""Named dimensions, materials and motor figures of one Z-(XX) segment.

All lengths in metres, masses in kilograms, angles in radians. The paper gives materials,
motor figures and the design criterion of the legs; the dimensions are ours, chosen to match the
paper's statements (segment length about the stair tread of 0.2 m; foot clearance about twice
the 0.04 m stair riser). Every part's mass is computed from its volume and density here, so the
MJCF and the stiffness derivation use the same numbers.
"""

from __future__ import annotations

import math

# Materials (paper, Table "Simulated robot properties").
PLA_DENSITY = 1240.0  # kg/m^3, 3D-printed / laser-cut parts
STEEL_DENSITY = 8000.0  # kg/m^3, 300 stainless compliant parts

# Dynamixel MX-64 (paper + e-manual, 14.8 V figures).
MX64_MASS = 0.126  # kg
MX64_SIZE = (0.0402, 0.0611, 0.041)  # m, full box (x, y, z) as mounted
MX64_NO_LOAD_SPEED = 78.0 * 2.0 * math.pi / 60.0  # rad/s (8.17)
MX64_STALL_TORQUE = 7.3  # N m, holding torque
# Reflected rotor inertia of the 200:1 gearbox; not in the paper, an estimate of a coreless
# motor's rotor (about 1e-7 kg m^2) times the gear ratio squared.
MX64_ARMATURE = 0.004  # kg m^2
# Back-EMF damping of a DC motor: its torque-speed line runs from stall torque at rest to zero
# at no-load speed, i.e. a viscous term of slope stall / no-load speed on top of the clamped drive.
MX64_BACK_EMF_DAMPING = MX64_STALL_TORQUE / MX64_NO_LOAD_SPEED  # N m s/rad (0.89)

# Segment layout.
SEGMENT_SPACING = 0.20  # m, distance between consecutive segment origins (stair tread 0.2 m)
HIP_HALF_WIDTH = 0.05  # m, lateral offset of each roll axis from the yaw axis
BACKBONE_PLATE = (0.16, 0.06, 0.003)  # m, PLA frame plate carrying the yaw motor and the link
HIP_PLATE = (0.06, 0.12, 0.003)  # m, PLA bracket carrying both roll motors
LEG_BRACKET_PLATE = (0.03, 0.03, 0.003)  # m, PLA horn bracket at each leg root

# Compliant leg: a steel strip in 3 equal rigid pieces joined by 2 hinges (paper).
LEG_LENGTH = 0.15  # m, roll axis to foot centre
LEG_PIECES = 3
LEG_PIECE_LENGTH = LEG_LENGTH / LEG_PIECES  # m
LEG_WIDTH = 0.012  # m, length/width 12.5, about a cockroach leg's slenderness
LEG_THICKNESS = 0.0015  # m
FOOT_RADIUS = 0.01  # m, small sphere: hfield collision cost grows with foot size (NOTES 3)

# Joint ranges.
YAW_RANGE = (-0.6, 0.6)  # rad (paper)
ROLL_RANGE = (-math.pi / 2, math.pi / 2)  # rad, mechanical range (paper); control uses [-1, 0]
ROLL_CONTROL_RANGE = (-1.0, 0.0)  # rad, the range the controller's targets are clipped to
FLEX_RANGE = (-0.8, 0.8)  # rad, compliant hinge, far beyond working deflections
BACKBONE_PITCH_RANGE = (-0.5, 0.5)  # rad

# Passive backbone pitch joint between segments (simulation only, paper "Hardware Design").
# Stiffness: the joint holds half a segment's weight at half a segment spacing with about 2
# degrees of bend (0.5 * 0.5 kg * 9.81 * 0.1 m / 0.035 rad ~ 7 N m/rad), doubled for margin.
BACKBONE_PITCH_STIFFNESS = 15.0  # N m/rad
BACKBONE_PITCH_DAMPING = 0.3  # N m s/rad, a few times critical for a segment's pitch inertia

# Compliant hinge damping and regularising armature: the hinge spring is explicit in time, so
# its natural frequency sqrt(k / I) must stay well below 1 / dt; the armature keeps it so at
# dt = 2 ms without changing the static deflection that the design criterion fixes.
FLEX_DAMPING = 0.05  # N m s/rad
FLEX_ARMATURE = 1.0e-4  # kg m^2

# Design criterion of the legs (paper): standing on 3 legs at roll 45 degrees, the body sinks
# 10% of its unloaded height.
DESIGN_ROLL = -math.pi / 4  # rad
DESIGN_SAG_FRACTION = 0.10
DESIGN_SEGMENTS = 3  # the criterion is stated for the hexapod

# Default servo gains (position PD in the torque-limited motor model).
DEFAULT_KP = 20.0  # N m/rad
DEFAULT_KV = 0.05  # N m s/rad, on top of the back-EMF damping

GRAVITY = 9.81  # m/s^2


def box_mass(size: tuple[float, float, float], density: float) -> float:
    """Mass (kg) of a solid box of full edge lengths ``size`` (m) and ``density`` (kg/m^3)."""
    return size[0] * size[1] * size[2] * density


LEG_PIECE_MASS = box_mass((LEG_WIDTH, LEG_PIECE_LENGTH, LEG_THICKNESS), STEEL_DENSITY)  # kg
FOOT_MASS = 4.0 / 3.0 * math.pi * FOOT_RADIUS**3 * PLA_DENSITY  # kg, printed foot
BACKBONE_PLATE_MASS = box_mass(BACKBONE_PLATE, PLA_DENSITY)  # kg
HIP_PLATE_MASS = box_mass(HIP_PLATE, PLA_DENSITY)  # kg
LEG_BRACKET_MASS = box_mass(LEG_BRACKET_PLATE, PLA_DENSITY)  # kg
LEG_MASS = LEG_BRACKET_MASS + LEG_PIECES * LEG_PIECE_MASS + FOOT_MASS  # kg, one leg
SEGMENT_MASS = BACKBONE_PLATE_MASS + HIP_PLATE_MASS + 3 * MX64_MASS + 2 * LEG_MASS  # kg


def unloaded_height(roll: float = DESIGN_ROLL) -> float:
    """Height (m) of the roll axes above flat ground with rigid legs at ``roll`` (rad, < 0)."""
    return LEG_LENGTH * math.sin(-roll) + FOOT_RADIUS


def leg_sag(force: float, flex_stiffness: float, servo_kp: float, roll: float = DESIGN_ROLL) -> float:
    """Vertical sag (m) of one leg's foot relative to its roll axis under a vertical foot force.

    Exact (large-deflection) statics of the 3-piece leg: the roll servo (stiffness ``servo_kp``
    about the axis) and the 2 compliant hinges (``flex_stiffness`` at l and 2l from the axis) each
    balance the moment of the force about them, F times the horizontal distance to the foot in
    the deflected shape; solved by fixed-point iteration. Force in N, stiffnesses in N m/rad.
    """
    lp = LEG_PIECE_LENGTH
    theta = -roll  # rad below horizontal
    bends = [0.0, 0.0, 0.0]  # servo, hinge 1, hinge 2 (rad, toward up)
    stiff = [servo_kp, flex_stiffness, flex_stiffness]
    for _ in range(200):
        angles = [theta - sum(bends[: k + 1]) for k in range(3)]  # piece angles below horizontal
        new = [force * lp * sum(math.cos(a) for a in angles[k:]) / stiff[k] for k in range(3)]
        if max(abs(a - b) for a, b in zip(new, bends, strict=True)) < 1e-12:
            break
        bends = new
    depth = lp * sum(math.sin(theta - sum(bends[: k + 1])) for k in range(3))
    return LEG_LENGTH * math.sin(theta) - depth


TRIPOD_LOAD_FRACTIONS = (0.25, 0.5, 0.25)


def derive_flex_stiffness(servo_kp: float = DEFAULT_KP) -> float:
    """Torsional stiffness (N m/rad) of each compliant leg hinge from the paper's criterion.

    Setting: the hexapod (3 segments, total weight W) stands on an alternating tripod (front-left,
    middle-right, rear-left feet), each stance leg at roll 45 degrees below horizontal, yaw 0,
    backbone rigid, feet free to slide (vertical ground reactions only).

    1. Loads: the body is a rigid plate on three supports; the centre of mass lies above the
       middle segment on the centreline, so its barycentric coordinates in the foot triangle,
       which are also the load fractions, are lambda = (1/4, 1/2, 1/4).
    2. One leg under a vertical foot force F: the roll servo (a spring of stiffness kp about the
       roll axis) and the hinges at l and 2l (stiffness k) each carry the moment F x (horizontal
       distance to the foot). Small deflections would give a vertical compliance
       cos^2(45 deg) (5 l^2 / k + 9 l^2 / kp); the hinges bend by up to about 8 degrees here, which
       lengthens the lever arms by some 15%, so ``leg_sag`` solves the exact statics instead.
    3. Sag of the centre: the plate height at the centre of mass is the lambda-weighted mean of
       the support sags: sag = sum_i lambda_i leg_sag(lambda_i W).
    4. Criterion: sag = 0.10 h0, h0 = L sin(45 deg) + r_foot (``unloaded_height``); k is found by
       bisection (sag falls monotonically with k).

    The same legs are used for every segment count (identical segments). Checked in simulation
    by ``tests/test_model.py::test_leg_stiffness_gives_design_sag``; what that check adds on top
    (ground penetration, the legs' own weight) is within its tolerance.
    """
    weight = DESIGN_SEGMENTS * SEGMENT_MASS * GRAVITY  # N
    target = DESIGN_SAG_FRACTION * unloaded_height()  # m

    def sag(k):
        return sum(lam * leg_sag(lam * weight, k, servo_kp) for lam in TRIPOD_LOAD_FRACTIONS)

    lo, hi = 0.05, 1.0e4
    if sag(hi) >= target:
        raise ValueError(
            f"servo_kp={servo_kp} N m/rad is too soft: the servo alone sinks more than the design sag; use a larger kp"
        )
    for _ in range(100):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if sag(mid) > target else (lo, mid)
    return hi

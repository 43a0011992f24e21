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

# Paper constraints the layout is derived from (walking-any-legs.tex, "Experimental Setup" and
# Table I). Each dimension below names the constraint that fixes it.
STAIR_TREAD = 0.2  # m, "step length 0.2 m, ... approximating the segment length" (line 298)
STAIR_RISER = 0.04  # m, "height 0.04 m ... half the foot clearance" (line 298)
FOOT_CLEARANCE = 2.0 * STAIR_RISER  # m, so the design clearance is 0.08 m (line 298)
TABLE1_PHI_UP = -0.1  # rad, lifted-leg roll (Table I)
TABLE1_PHI_DOWN = -1.0  # rad, minimum leg roll (Table I)
# With Table I's touchdown offset (0.6 rad) the stance target of a leg landing anywhere below
# -0.4 rad clips at phi_down, so under Table I every standing leg stands at phi_down.
OPERATING_STANCE_ROLL = TABLE1_PHI_DOWN  # rad
DESIGN_SLOPE_DEG = 13.3  # degrees, hill slope with "the COM within the support polygon" (line 296)

# Segment layout.
SEGMENT_SPACING = STAIR_TREAD  # m, distance between consecutive segment origins (line 298)
# Two MX-64 roll motors stand side by side across the segment, shafts along x, the horn centred
# on each motor's 40.2 mm width: the roll axes sit half a motor width from the yaw axis, the
# most compact layout of two motors. The hip width sets how far a stance foot is swept along the
# body, r sin(psi_max) with r = w + L cos|phi|, against half a segment spacing: the slope margin
# (model/stability.py, tested) is what it buys.
HIP_HALF_WIDTH = MX64_SIZE[0] / 2  # m (0.0201)
BACKBONE_PLATE = (0.16, 0.06, 0.003)  # m, PLA frame plate carrying the yaw motor and the link
HIP_PLATE = (0.06, 2 * MX64_SIZE[0], 0.003)  # m, PLA bracket carrying both roll motors
LEG_BRACKET_PLATE = (0.03, 0.03, 0.003)  # m, PLA horn bracket at each leg root

# Compliant leg: a steel strip in 3 equal rigid pieces joined by 2 hinges (paper). Its length
# is fixed by the foot clearance: lifting a leg from the operating stance roll to phi_up raises
# the foot by L (sin|phi_down| - sin|phi_up|) relative to the roll axis, less the static sag of
# the standing legs (which lowers the body); ``derive_leg_length`` solves for L (0.1155 m).
LEG_PIECES = 3
LEG_WIDTH = 0.012  # m, steel strip width (a cantilever's width only scales its mass here)
LEG_THICKNESS = 0.0015  # m
FOOT_RADIUS = 0.01  # m, small sphere: hfield collision cost grows with foot size (NOTES 3)

# Body contact with the terrain (spheres: box-heightfield contact is ~18x dearer, NOTES 6).
# One sphere under each roll motor, touching the motor's underside, so that a sagging or fallen
# body rests on the ground instead of passing through it.
BODY_CONTACT_RADIUS = 0.015  # m
# Roll motors stand upright (61.1 mm tall, 40.2 mm across), horn axis 12.5 mm above the motor's
# underside (an estimate from the MX-64 drawing), so the motor body sits above the roll axis.
ROLL_MOTOR_UNDERSIDE = -0.0125  # m, motor underside relative to the roll axis
ROLL_MOTOR_CENTRE_Z = ROLL_MOTOR_UNDERSIDE + MX64_SIZE[1] / 2  # m, above the roll axis
BODY_CONTACT_Z = ROLL_MOTOR_UNDERSIDE + BODY_CONTACT_RADIUS  # m, sphere centre: its bottom is the underside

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
# Stance roll whose unloaded height is the nominal standing height of the fall test (and of the
# tests' "did not fall" checks).
NOMINAL_STANCE_ROLL = -0.8  # rad
DESIGN_SAG_FRACTION = 0.10
DESIGN_SEGMENTS = 3  # the criterion is stated for the hexapod

# Default servo gains (position PD in the torque-limited motor model).
DEFAULT_KP = 20.0  # N m/rad
DEFAULT_KV = 0.05  # N m s/rad, on top of the back-EMF damping

GRAVITY = 9.81  # m/s^2


def box_mass(size: tuple[float, float, float], density: float) -> float:
    """Mass (kg) of a solid box of full edge lengths ``size`` (m) and ``density`` (kg/m^3)."""
    return size[0] * size[1] * size[2] * density


LEG_LENGTH = 0.1155  # m, roll axis to foot centre; equals derive_leg_length() to 0.5 mm (tested)
FOOT_MASS = 4.0 / 3.0 * math.pi * FOOT_RADIUS**3 * PLA_DENSITY  # kg, printed foot
BACKBONE_PLATE_MASS = box_mass(BACKBONE_PLATE, PLA_DENSITY)  # kg
HIP_PLATE_MASS = box_mass(HIP_PLATE, PLA_DENSITY)  # kg
LEG_BRACKET_MASS = box_mass(LEG_BRACKET_PLATE, PLA_DENSITY)  # kg


def leg_piece_mass(leg_length: float = LEG_LENGTH) -> float:
    """Mass (kg) of one of the 3 steel pieces of a leg of ``leg_length`` (m)."""
    return box_mass((LEG_WIDTH, leg_length / LEG_PIECES, LEG_THICKNESS), STEEL_DENSITY)


def leg_mass(leg_length: float = LEG_LENGTH) -> float:
    """Mass (kg) of one leg: horn bracket, 3 steel pieces, foot."""
    return LEG_BRACKET_MASS + LEG_PIECES * leg_piece_mass(leg_length) + FOOT_MASS


def segment_mass(leg_length: float = LEG_LENGTH) -> float:
    """Mass (kg) of one segment: plates, 3 motors, 2 legs."""
    return BACKBONE_PLATE_MASS + HIP_PLATE_MASS + 3 * MX64_MASS + 2 * leg_mass(leg_length)


LEG_PIECE_LENGTH = LEG_LENGTH / LEG_PIECES  # m
LEG_PIECE_MASS = leg_piece_mass()  # kg
LEG_MASS = leg_mass()  # kg, one leg
SEGMENT_MASS = segment_mass()  # kg


def unloaded_height(roll: float = DESIGN_ROLL, leg_length: float = LEG_LENGTH) -> float:
    """Height (m) of the roll axes above flat ground with rigid legs at ``roll`` (rad, < 0)."""
    return leg_length * math.sin(-roll) + FOOT_RADIUS


def leg_sag(
    force: float, flex_stiffness: float, servo_kp: float, roll: float = DESIGN_ROLL, leg_length: float = LEG_LENGTH
) -> float:
    """Vertical sag (m) of one leg's foot relative to its roll axis under a vertical foot force.

    Exact (large-deflection) statics of the 3-piece leg: the roll servo (stiffness ``servo_kp``
    about the axis) and the 2 compliant hinges (``flex_stiffness`` at l and 2l from the axis) each
    balance the moment of the force about them, F times the horizontal distance to the foot in
    the deflected shape; solved by fixed-point iteration. Force in N, stiffnesses in N m/rad.
    """
    lp = leg_length / LEG_PIECES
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
    return leg_length * math.sin(theta) - depth


TRIPOD_LOAD_FRACTIONS = (0.25, 0.5, 0.25)


def tripod_sag(flex_stiffness: float, servo_kp: float, roll: float, leg_length: float = LEG_LENGTH) -> float:
    """Sag (m) of the hexapod's centre of mass standing on a tripod at ``roll`` (steps 1-3 below)."""
    weight = DESIGN_SEGMENTS * segment_mass(leg_length) * GRAVITY  # N
    return sum(lam * leg_sag(lam * weight, flex_stiffness, servo_kp, roll, leg_length) for lam in TRIPOD_LOAD_FRACTIONS)


def derive_flex_stiffness(servo_kp: float = DEFAULT_KP, leg_length: float = LEG_LENGTH) -> float:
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
    target = DESIGN_SAG_FRACTION * unloaded_height(DESIGN_ROLL, leg_length)  # m

    def sag(k):
        return tripod_sag(k, servo_kp, DESIGN_ROLL, leg_length)

    lo, hi = 0.05, 1.0e4
    if sag(hi) >= target:
        raise ValueError(
            f"servo_kp={servo_kp} N m/rad is too soft: the servo alone sinks more than the design sag; use a larger kp"
        )
    for _ in range(100):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if sag(mid) > target else (lo, mid)
    return hi


DEFAULT_FLEX_STIFFNESS = derive_flex_stiffness()  # N m/rad (3.45), at DEFAULT_KP

# Payload: one dense ball per backbone body, centred on the body's centre of mass, so that it
# adds mass without moving the centre of mass or turning the principal axes.
PAYLOAD_RADIUS = 0.01  # m; adds 2/5 m r^2 to each principal inertia


def swing_clearance(leg_length: float = LEG_LENGTH, servo_kp: float = DEFAULT_KP) -> float:
    """Height (m) of a lifted foot above flat ground with the other legs standing (statics).

    The standing legs hold the roll axes at L sin|phi_down| + r_foot less the tripod sag at the
    operating stance roll; the lifted (unloaded, straight) leg at phi_up hangs L sin|phi_up| + r_foot
    below its axis.
    """
    k = derive_flex_stiffness(servo_kp, leg_length)
    axis = unloaded_height(OPERATING_STANCE_ROLL, leg_length) - tripod_sag(
        k, servo_kp, OPERATING_STANCE_ROLL, leg_length
    )
    return axis - (leg_length * math.sin(-TABLE1_PHI_UP) + FOOT_RADIUS)


def derive_leg_length(servo_kp: float = DEFAULT_KP) -> float:
    """Leg length (m) whose swing clearance under Table I is ``FOOT_CLEARANCE`` (bisection)."""
    lo, hi = 0.05, 0.3
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if swing_clearance(mid, servo_kp) < FOOT_CLEARANCE else (lo, mid)
    return 0.5 * (lo + hi)

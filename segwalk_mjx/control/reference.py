"""Plain-Python reference of the segmental controller: readable, event-driven, no JAX.

It is the oracle the vectorised controller (``segwalk_mjx.control.fsm``) is held to, and the
controller of the CPU-MuJoCo baseline (the paper's own way of running it). Every rule is
written out once here, in words and code; ``docs/CONTROLLER.md`` lists which rules come from the
paper and which are our reconstruction.

One control step, for all segments at once (synchronous update):
1. every yaw FSM takes at most one transition, looking at the states at the start of the step
   (its own, its front neighbour's, its lifted leg's) and at the sensors;
2. every leg FSM takes at most one transition, looking at its own state, the sensors, and the
   yaw FSM's state after step 1 (lift commands, holding, touchdown);
3. targets are read off the new states.
"""

from __future__ import annotations

import dataclasses
import math

from segwalk_mjx.control.params import ControllerParams, delay_steps
from segwalk_mjx.model.dims import ROLL_CONTROL_RANGE

# Yaw phases; a yaw state is (phase, direction s in {+1, -1}). STROKE(s) = WAIT_RISE..WAIT_FALL.
SYNC, WAIT_RISE, SWING, WAIT_FALL = "SYNC", "WAIT_RISE", "SWING", "WAIT_FALL"
YAW_PHASES = (SYNC, WAIT_RISE, SWING, WAIT_FALL)
# Leg states.
STAND, RISE, READY, FALL = "STAND", "RISE", "READY", "FALL"
LEG_STATES = (STAND, RISE, READY, FALL)
# The leg lifted during STROKE(s): yaw clockwise (s = +1) swings the left foot forward.
LIFTED_LEG = {+1: 0, -1: 1}  # s -> leg index (0 = left, 1 = right)
ROLL_TARGET_RANGE = ROLL_CONTROL_RANGE  # rad, stance targets are clipped to it


@dataclasses.dataclass
class YawFSM:
    phase: str
    direction: int  # +1 or -1
    steps_in_state: int = 0

    @property
    def in_stroke(self) -> bool:
        return self.phase != SYNC


@dataclasses.dataclass
class LegFSM:
    state: str
    stance_target: float  # rad, roll held in STAND


@dataclasses.dataclass
class SegmentFSM:
    yaw: YawFSM
    legs: list  # [LegFSM left, LegFSM right]


class ReferenceController:
    """The controller of an N-segment robot. Segment 0 is the head."""

    def __init__(self, segments: list[SegmentFSM], params: ControllerParams, control_dt: float):
        self.segments = segments
        self.p = params
        self.dt = control_dt
        self.rise_steps = int(delay_steps(params.t_rise, control_dt))
        self.fall_steps = int(delay_steps(params.t_fall, control_dt))
        self.head_steps = int(delay_steps(params.head_sync_delay, control_dt))

    # ---- one control step -------------------------------------------------------------------
    def step(self, yaw_angle, roll_angle, contact):
        """Advance one control step.

        Args:
            yaw_angle: N yaw angles psi (rad).
            roll_angle: N pairs [left, right] of roll angles phi (rad).
            contact: N pairs of booleans, foot touching the ground.
        Returns:
            (yaw_targets: list of N floats, roll_targets: list of N [left, right] floats), rad.
        """
        p = self.p
        old = [(s.yaw.phase, s.yaw.direction) for s in self.segments]
        old_legs = [[leg.state for leg in s.legs] for s in self.segments]
        lift_events = []  # (segment, leg) pairs lifted this step

        # 1. yaw FSMs, from the states at the start of the step.
        for i, seg in enumerate(self.segments):
            yaw = seg.yaw
            phase, s = old[i]
            next_phase, next_dir = phase, s
            if phase == SYNC:
                # SYNC(s) waits until the segment in front strokes the other way; the head, with
                # no one in front, goes after head_sync_delay.
                if i == 0:
                    go = yaw.steps_in_state >= self.head_steps
                else:
                    front_phase, front_dir = old[i - 1]
                    go = front_phase != SYNC and front_dir == -s
                if go:
                    next_phase = WAIT_RISE
                    lift_events.append((i, LIFTED_LEG[s]))
            elif phase == WAIT_RISE:
                leg_ready = old_legs[i][LIFTED_LEG[s]] == READY
                if leg_ready and yaw.steps_in_state >= self.rise_steps:
                    next_phase = SWING
            elif phase == SWING:
                if s * yaw_angle[i] >= p.psi_thres:
                    next_phase = WAIT_FALL  # the leg is told to touch down (step 2)
            elif phase == WAIT_FALL:
                # WAIT_FALL gives the leg time to fall (paper: T_fall lets the leg "rise and fall
                # before swinging"): it ends once T_fall has passed and the falling leg stands, so
                # the next stroke never lifts the other leg while this one is still in the air.
                leg_down = old_legs[i][LIFTED_LEG[s]] == STAND
                if leg_down and yaw.steps_in_state >= self.fall_steps:
                    next_phase, next_dir = SYNC, -s
            if (next_phase, next_dir) != (phase, s):
                yaw.phase, yaw.direction, yaw.steps_in_state = next_phase, next_dir, 0
            else:
                yaw.steps_in_state += 1

        # 2. leg FSMs.
        for i, seg in enumerate(self.segments):
            yaw = seg.yaw
            for j, leg in enumerate(seg.legs):
                phi = roll_angle[i][j]
                # The yaw FSM holds a leg up only in WAIT_RISE and SWING of the stroke that lifts it;
                # anywhere else (touchdown at SWING -> WAIT_FALL, or STROKE left early) it falls.
                held_up = yaw.phase in (WAIT_RISE, SWING) and LIFTED_LEG[yaw.direction] == j
                lifted_now = (i, j) in lift_events
                if leg.state == STAND:
                    if lifted_now:
                        leg.state = RISE
                elif leg.state == RISE:
                    if not held_up:
                        leg.state = FALL
                    elif phi > p.phi_up_thres:
                        leg.state = READY
                elif leg.state == READY:
                    if not held_up:
                        leg.state = FALL
                elif leg.state == FALL:
                    if lifted_now:
                        leg.state = RISE  # a new lift pre-empts an unfinished fall
                    elif contact[i][j] or phi <= p.phi_down + p.fall_reach_tol:
                        leg.state = STAND
                        # Touchdown offset: press on by delta_phi past the contact roll.
                        lo, hi = ROLL_TARGET_RANGE
                        leg.stance_target = min(max(phi - p.delta_phi, lo), hi)

        return self.targets()

    def targets(self):
        """Current targets: yaw (rad, N) and roll (rad, N x 2) read off the states."""
        p = self.p
        yaw_t, roll_t = [], []
        for seg in self.segments:
            s = seg.yaw.direction
            # SWING(s)/WAIT_FALL(s) drive to s * psi_max; SYNC(s)/WAIT_RISE(s) hold -s * psi_max,
            # where the previous stroke left the yaw.
            yaw_t.append(s * p.psi_max if seg.yaw.phase in (SWING, WAIT_FALL) else -s * p.psi_max)
            row = []
            for leg in seg.legs:
                if leg.state == STAND:
                    row.append(leg.stance_target)
                elif leg.state in (RISE, READY):
                    row.append(p.phi_up)
                else:
                    row.append(p.phi_down)
            roll_t.append(row)
        return yaw_t, roll_t


class ReferenceProfile:
    """Trapezoidal velocity profile of one actuator (Dynamixel-style), plain Python floats.

    Each step: the desired velocity points at the goal with magnitude min(v_max, v_stop(|e|))
    (cruise, or the braking curve that stops exactly at the goal: triangular for short moves);
    v_stop is the discrete-time braking curve, the largest speed from which slowing by a dt per
    step covers at most the distance e: a dt (sqrt(1/4 + 2 e / (a dt^2)) - 1/2), which tends to
    the continuous sqrt(2 a e) and, unlike it, does not chatter near the goal;
    the velocity moves toward it by at most a * dt (so it stays continuous when the goal jumps);
    the position integrates the new velocity. A step that would cross the goal at a speed
    below 2 a dt lands on it and stops.
    """

    def __init__(self, position: float, velocity: float = 0.0):
        self.position = float(position)
        self.velocity = float(velocity)

    def step(self, goal: float, v_max: float, a_max: float, dt: float) -> float:
        error = goal - self.position
        v_stop = a_max * dt * (math.sqrt(0.25 + 2.0 * abs(error) / (a_max * dt * dt)) - 0.5)
        v_des = math.copysign(min(v_max, v_stop), error)
        dv = min(max(v_des - self.velocity, -a_max * dt), a_max * dt)
        v_new = self.velocity + dv
        p_new = self.position + v_new * dt
        crossed = (goal - p_new) * error <= 0.0
        if crossed and abs(v_new) <= 2.0 * a_max * dt:
            p_new, v_new = goal, 0.0
        self.position, self.velocity = p_new, v_new
        return p_new


# ---- integer codes shared with the vectorised controller --------------------------------------
def yaw_code(phase: str, direction: int) -> int:
    """Integer code of a yaw state: phase index + 4 * (0 for s = +1, 1 for s = -1)."""
    return YAW_PHASES.index(phase) + (0 if direction > 0 else 4)


def yaw_from_code(code: int) -> tuple[str, int]:
    return YAW_PHASES[code % 4], (+1 if code < 4 else -1)


def leg_code(state: str) -> int:
    return LEG_STATES.index(state)


def controller_from_codes(yaw_codes, yaw_steps, leg_codes, stance_targets, params, control_dt):
    """Reference controller from the integer state arrays the vectorised controller uses."""
    segments = []
    for i in range(len(yaw_codes)):
        phase, s = yaw_from_code(int(yaw_codes[i]))
        legs = [LegFSM(LEG_STATES[int(leg_codes[i][j])], float(stance_targets[i][j])) for j in range(2)]
        segments.append(SegmentFSM(YawFSM(phase, s, int(yaw_steps[i])), legs))
    return ReferenceController(segments, params, control_dt)


def codes_of(ctrl: ReferenceController):
    """(yaw codes, yaw steps, leg codes, stance targets) of a reference controller."""
    yc = [yaw_code(s.yaw.phase, s.yaw.direction) for s in ctrl.segments]
    ys = [s.yaw.steps_in_state for s in ctrl.segments]
    lc = [[leg_code(leg.state) for leg in s.legs] for s in ctrl.segments]
    st = [[leg.stance_target for leg in s.legs] for s in ctrl.segments]
    return yc, ys, lc, st

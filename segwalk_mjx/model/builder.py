"""Procedural MjSpec builder of the N-segment Z-(XX) robot on the terrain heightfield.

Kinematic tree: the free joint sits on the middle segment, the chain grows toward the head
(+x) and the tail (-x) from there, which halves the tree depth MJX walks level by level
(NOTES 3). Per segment: backbone body (yaw motor), hip body on the yaw hinge (two roll motors),
two legs of 3 rigid pieces joined by 2 compliant hinges, a sphere foot with a touch site. Feet
and two body spheres per segment (under the roll motors) collide, and only with the terrain.

Sign conventions (paper): yaw psi positive = clockwise seen from above (hinge axis -z); leg roll
phi positive = up for both legs (left axis +x, right axis -x). Segment 0 is the head.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from segwalk_mjx.model import dims
from segwalk_mjx.terrain.grid import DEFAULT_GRID, TerrainGrid

LEG_SIDES = ("L", "R")  # leg index 0 = left (+y), 1 = right (-y)
MAX_SEGMENTS = 32


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """Solver settings; all static (a change recompiles)."""

    timestep: float = 0.002  # s
    iterations: int = 4
    ls_iterations: int = 8
    solver: str = "newton"  # newton | cg
    cone: str = "pyramidal"  # pyramidal | elliptic
    jacobian: str = "auto"  # auto | dense | sparse
    # Foot-ground sliding friction, on both sides of every terrain contact (MuJoCo takes the larger
    # of the two geoms' coefficients). The paper gives none (line 388); 1.0 is MuJoCo's default and
    # what every result up to commit 1fb3469 used (their 0.8 on the robot's side never took effect).
    friction: float = 1.0
    foot_condim: int = 3  # 1 = frictionless (used by the stiffness test)
    # MJX's ``max_contact_points``: at most this many terrain contacts per step, the deepest
    # (0: every candidate, 4 per sphere). Dropped candidates that do not touch change nothing; a
    # trial where the cap may have dropped a touching one is flagged (``contact_cap_hit``).
    # CPU MuJoCo ignores it.
    contact_cap: int = 0
    # Armature of the compliant leg hinges (kg m^2): their inertia is mostly this, so it sets how
    # far an unconverged contact solve kicks them (docs/BENCHMARKS.md, "Why 2 / 4 iterations
    # diverge"). The shipped value is dims.FLEX_ARMATURE; 1e-3 kept 2 / 4 iterations stable.
    flex_armature: float = dims.FLEX_ARMATURE

    def __post_init__(self):
        if not 1e-4 <= self.timestep <= 0.01:
            raise ValueError(f"physics.timestep={self.timestep} outside [1e-4, 0.01] s")
        if not 1 <= self.iterations <= 100:
            raise ValueError(f"physics.iterations={self.iterations} outside [1, 100]")
        if not 1 <= self.ls_iterations <= 100:
            raise ValueError(f"physics.ls_iterations={self.ls_iterations} outside [1, 100]")
        for name, value, allowed in (
            ("solver", self.solver, ("newton", "cg")),
            ("cone", self.cone, ("pyramidal", "elliptic")),
            ("jacobian", self.jacobian, ("auto", "dense", "sparse")),
        ):
            if value not in allowed:
                raise ValueError(f"physics.{name}={value!r} not in {allowed}")
        if self.foot_condim not in (1, 3):
            raise ValueError(f"physics.foot_condim={self.foot_condim} not in (1, 3)")
        if not 0.0 <= self.friction <= 5.0:
            raise ValueError(f"physics.friction={self.friction} outside [0, 5]")
        if not isinstance(self.contact_cap, int) or not 0 <= self.contact_cap <= 10_000:
            raise ValueError(f"physics.contact_cap={self.contact_cap!r} must be an integer in [0, 10000] (0: no cap)")
        if not 1e-5 <= self.flex_armature <= 1e-2:
            raise ValueError(f"physics.flex_armature={self.flex_armature} outside [1e-5, 1e-2] kg m^2")


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """Static structure of one robot: a new value is a new compiled model.

    The physical values here (gains, torque limit, stiffnesses, payload, ``physics.friction``)
    build the base model only: the batched rollout (``Simulator``) and ``CpuReferenceRunner``
    overwrite them per trial with the ``ControllerParams`` physical fields, whose defaults are
    the defaults here. Plain CPU MuJoCo users of ``build_model`` get these values.
    """

    n_segments: int = 3
    physics: PhysicsConfig = PhysicsConfig()
    grid: TerrainGrid = DEFAULT_GRID
    servo_kp: float = dims.DEFAULT_KP  # N m/rad; baked into the compiled model
    servo_kv: float = dims.DEFAULT_KV  # N m s/rad
    flex_stiffness: float | None = None  # N m/rad; None = derived from the design criterion
    backbone_stiffness: float = dims.BACKBONE_PITCH_STIFFNESS  # N m/rad
    torque_limit: float = dims.MX64_STALL_TORQUE  # N m, servo force range +-this
    payload_kg: float = 0.0  # kg, total, split evenly over the backbone bodies (dims.PAYLOAD_RADIUS)
    body_contact: bool = True  # spheres under the roll motors collide with the terrain

    def __post_init__(self):
        if not isinstance(self.n_segments, int) or not 2 <= self.n_segments <= MAX_SEGMENTS:
            raise ValueError(f"n_segments={self.n_segments!r} must be an integer in [2, {MAX_SEGMENTS}]")
        if self.servo_kp <= 0:
            raise ValueError(f"servo_kp={self.servo_kp} must be > 0 N m/rad")
        if self.torque_limit <= 0:
            raise ValueError(f"torque_limit={self.torque_limit} must be > 0 N m")
        if self.payload_kg < 0:
            raise ValueError(f"payload_kg={self.payload_kg} must be >= 0 kg")

    @property
    def root_segment(self) -> int:
        """Index of the segment carrying the free joint (middle of the chain)."""
        return (self.n_segments - 1) // 2

    @property
    def leg_stiffness(self) -> float:
        """Compliant hinge stiffness (N m/rad) actually used."""
        if self.flex_stiffness is not None:
            return self.flex_stiffness
        return dims.derive_flex_stiffness(self.servo_kp)


def _box(body, name, size, mass, pos=(0, 0, 0), rgba=(0.8, 0.8, 0.8, 1)):
    g = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX)
    g.size = [s / 2 for s in size]
    g.pos = list(pos)
    g.mass = mass
    g.rgba = list(rgba)
    g.contype = 0
    g.conaffinity = 0
    return g


def _hinge(body, name, axis, rng, damping=0.0, stiffness=0.0, armature=0.0, pos=(0, 0, 0)):
    j = body.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_HINGE)
    j.axis = list(axis)
    j.pos = list(pos)
    j.range = list(rng)
    j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    j.damping = [damping, 0, 0]
    j.stiffness = [stiffness, 0, 0]
    j.armature = armature
    return j


def _add_leg(cfg: RobotConfig, hip, seg: int, side: int):
    sgn = 1.0 if side == 0 else -1.0  # +y for left
    tag = f"seg{seg}_{LEG_SIDES[side]}"
    leg = hip.add_body(name=f"{tag}_leg1", pos=[0, sgn * dims.HIP_HALF_WIDTH, 0])
    _hinge(
        leg,
        f"{tag}_roll",
        (sgn, 0, 0),
        dims.ROLL_RANGE,
        damping=dims.MX64_BACK_EMF_DAMPING,
        armature=dims.MX64_ARMATURE,
    )
    lp = dims.LEG_PIECE_LENGTH
    steel = (0.35, 0.38, 0.42, 1)
    _box(leg, f"{tag}_bracket", dims.LEG_BRACKET_PLATE, dims.LEG_BRACKET_MASS, rgba=(0.9, 0.5, 0.1, 1))
    piece_size = (dims.LEG_WIDTH, lp, dims.LEG_THICKNESS)
    _box(leg, f"{tag}_piece1", piece_size, dims.LEG_PIECE_MASS, pos=(0, sgn * lp / 2, 0), rgba=steel)
    parent = leg
    for k in (2, 3):
        child = parent.add_body(name=f"{tag}_leg{k}", pos=[0, sgn * lp, 0])
        _hinge(
            child,
            f"{tag}_flex{k - 1}",
            (sgn, 0, 0),
            dims.FLEX_RANGE,
            damping=dims.FLEX_DAMPING,
            stiffness=cfg.leg_stiffness,
            armature=cfg.physics.flex_armature,
        )
        _box(child, f"{tag}_piece{k}", piece_size, dims.LEG_PIECE_MASS, pos=(0, sgn * lp / 2, 0), rgba=steel)
        parent = child
    foot = parent.add_geom(name=f"{tag}_foot", type=mujoco.mjtGeom.mjGEOM_SPHERE)
    foot.size = [dims.FOOT_RADIUS, 0, 0]
    foot.pos = [0, sgn * lp, 0]
    foot.mass = dims.FOOT_MASS
    foot.rgba = [0.1, 0.1, 0.1, 1]
    _touches_terrain(foot, cfg)
    site = parent.add_site(name=f"{tag}_foot_site", pos=[0, sgn * lp, 0])
    site.type = mujoco.mjtGeom.mjGEOM_SPHERE
    site.size = [1.5 * dims.FOOT_RADIUS, 0, 0]


def _terrain_friction(cfg: RobotConfig) -> list[float]:
    """(sliding, torsional, rolling) friction of the terrain and of everything touching it."""
    return [cfg.physics.friction, 0.005, 0.0001]


def _touches_terrain(geom, cfg: RobotConfig):
    """Make ``geom`` collide with the terrain (contype 1) but never with the robot itself."""
    geom.contype = 0
    geom.conaffinity = 1
    geom.condim = cfg.physics.foot_condim
    geom.friction = _terrain_friction(cfg)
    # Stiff contact so that ground penetration stays well below the legs' design sag.
    geom.solref = [max(0.005, 2.5 * cfg.physics.timestep), 1.0]


def _contact_sphere(body, name, pos, cfg: RobotConfig):
    """Massless, invisible sphere that collides with the terrain only (body contact)."""
    g = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_SPHERE)
    g.size = [dims.BODY_CONTACT_RADIUS, 0, 0]
    g.pos = list(pos)
    g.mass = 0.0
    g.rgba = [0.2, 0.2, 0.2, 0.0]
    _touches_terrain(g, cfg)
    return g


def _add_segment_contents(cfg: RobotConfig, body, seg: int):
    pla = (0.9, 0.75, 0.3, 1)
    motor = (0.15, 0.15, 0.15, 1)
    _box(body, f"seg{seg}_plate", dims.BACKBONE_PLATE, dims.BACKBONE_PLATE_MASS, pos=(0, 0, 0.025), rgba=pla)
    _box(body, f"seg{seg}_yaw_motor", dims.MX64_SIZE, dims.MX64_MASS, pos=(0, 0, 0.045), rgba=motor)
    hip = body.add_body(name=f"seg{seg}_hip")
    _hinge(
        hip,
        f"seg{seg}_yaw",
        (0, 0, -1),
        dims.YAW_RANGE,
        damping=dims.MX64_BACK_EMF_DAMPING,
        armature=dims.MX64_ARMATURE,
    )
    _box(hip, f"seg{seg}_hip_plate", dims.HIP_PLATE, dims.HIP_PLATE_MASS, pos=(0, 0, 0.0), rgba=pla)
    # Roll motors side by side across the segment, shaft along x; a contact sphere under each.
    roll_motor = (dims.MX64_SIZE[2], dims.MX64_SIZE[0], dims.MX64_SIZE[1])
    motor_z = dims.ROLL_MOTOR_CENTRE_Z
    for side, sgn in ((0, 1.0), (1, -1.0)):
        y = sgn * dims.MX64_SIZE[0] / 2
        _box(hip, f"seg{seg}_roll_motor_{LEG_SIDES[side]}", roll_motor, dims.MX64_MASS, pos=(0, y, motor_z), rgba=motor)
        if cfg.body_contact:
            _contact_sphere(hip, f"seg{seg}_{LEG_SIDES[side]}_belly", (0, y, dims.BODY_CONTACT_Z), cfg)
        _add_leg(cfg, hip, seg, side)


def build_spec(cfg: RobotConfig) -> mujoco.MjSpec:
    """MjSpec of the robot and terrain for a static ``cfg``."""
    n = cfg.n_segments
    spec = mujoco.MjSpec()
    spec.modelname = f"segwalk_{n}seg"
    spec.compiler.degree = False  # every angle here is in radians
    opt = spec.option
    opt.timestep = cfg.physics.timestep
    opt.iterations = cfg.physics.iterations
    opt.ls_iterations = cfg.physics.ls_iterations
    opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    opt.solver = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}[cfg.physics.solver]
    opt.cone = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}[
        cfg.physics.cone
    ]
    opt.jacobian = {
        "auto": mujoco.mjtJacobian.mjJAC_AUTO,
        "dense": mujoco.mjtJacobian.mjJAC_DENSE,
        "sparse": mujoco.mjtJacobian.mjJAC_SPARSE,
    }[cfg.physics.jacobian]
    if cfg.physics.contact_cap:
        spec.add_numeric(name="max_contact_points", data=[cfg.physics.contact_cap])
    spec.stat.extent = 2.0
    spec.visual.headlight.ambient = [0.4, 0.4, 0.4]

    grid = cfg.grid
    tex = spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D)
    tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_CHECKER
    tex.width = 256
    tex.height = 256
    tex.rgb1 = [0.55, 0.6, 0.55]
    tex.rgb2 = [0.45, 0.5, 0.45]
    mat = spec.add_material(name="terrain_mat")
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    mat.texrepeat = [16, 8]
    hf = spec.add_hfield(name="terrain")
    hf.nrow = grid.nrow
    hf.ncol = grid.ncol
    hf.size = [grid.half_x, grid.y_half, grid.z_max, grid.base]
    hf.userdata = list(np.zeros(grid.nrow * grid.ncol))
    ground = spec.worldbody.add_geom(name="terrain", type=mujoco.mjtGeom.mjGEOM_HFIELD)
    ground.hfieldname = "terrain"
    ground.pos = [grid.center_x, 0, 0]
    ground.contype = 1
    ground.conaffinity = 0
    ground.friction = _terrain_friction(cfg)  # both sides of the contact: MuJoCo takes max(a, b)
    ground.material = "terrain_mat"
    light = spec.worldbody.add_light(name="sun", pos=[0, 0, 3], dir=[0, 0, -1])
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL

    root = cfg.root_segment
    bodies = {}
    head_x = 0.3  # m, head segment origin starts here (terrain features begin at x > 0.5)
    root_body = spec.worldbody.add_body(
        name=f"seg{root}", pos=[head_x - root * dims.SEGMENT_SPACING, 0, dims.unloaded_height()]
    )
    root_body.add_freejoint(name="root")
    bodies[root] = root_body
    # Grow toward the head (i < root) and the tail (i > root); each child carries the backbone
    # pitch joint at the midpoint between it and its parent.
    for i in list(range(root - 1, -1, -1)) + list(range(root + 1, n)):
        parent_idx = i + 1 if i < root else i - 1
        dx = dims.SEGMENT_SPACING if i < root else -dims.SEGMENT_SPACING
        body = bodies[parent_idx].add_body(name=f"seg{i}", pos=[dx, 0, 0])
        front, back = (i, i + 1) if i < root else (i - 1, i)
        _hinge(
            body,
            f"backbone{front}_{back}",
            (0, 1, 0),
            dims.BACKBONE_PITCH_RANGE,
            damping=dims.BACKBONE_PITCH_DAMPING,
            stiffness=cfg.backbone_stiffness,
            pos=(-dx / 2, 0, 0),
        )
        bodies[i] = body
    for i in range(n):
        _add_segment_contents(cfg, bodies[i], i)

    # Three-quarter view from behind-left, following the root segment's centre of mass.
    cam_pos = np.array([-0.65, -0.8, 0.5])
    forward = -cam_pos / np.linalg.norm(cam_pos)  # looks at the tracked body
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    cam_quat = np.zeros(4)
    mujoco.mju_mat2Quat(cam_quat, np.stack([right, up, -forward], axis=1).flatten())
    cam = spec.worldbody.add_camera(name="follow", pos=list(cam_pos), quat=list(cam_quat))
    cam.mode = mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM
    cam.targetbody = f"seg{root}"

    # Actuators in a fixed order: per segment yaw, roll L, roll R.
    for i in range(n):
        for jname, rng in (
            (f"seg{i}_yaw", dims.YAW_RANGE),
            (f"seg{i}_L_roll", dims.ROLL_RANGE),
            (f"seg{i}_R_roll", dims.ROLL_RANGE),
        ):
            act = spec.add_actuator(name=f"{jname}_servo", target=jname)
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
            act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
            gain = np.zeros(10)
            gain[0] = cfg.servo_kp
            bias = np.zeros(10)
            bias[1] = -cfg.servo_kp
            bias[2] = -cfg.servo_kv
            act.gainprm = gain
            act.biasprm = bias
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.ctrlrange = list(rng)
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = [-cfg.torque_limit, cfg.torque_limit]
    for i in range(n):
        for s in LEG_SIDES:
            sens = spec.add_sensor(name=f"seg{i}_{s}_touch")
            sens.type = mujoco.mjtSensor.mjSENS_TOUCH
            sens.objtype = mujoco.mjtObj.mjOBJ_SITE
            sens.objname = f"seg{i}_{s}_foot_site"
    if cfg.payload_kg > 0:
        _add_payload(spec, cfg)
    return spec


def _add_payload(spec: mujoco.MjSpec, cfg: RobotConfig):
    """One dense ball of payload_kg / N on each backbone body, centred on the body's centre of
    mass as compiled without it (so that the centre of mass and principal axes stay put, which
    is what the per-trial payload of sim/physical.py writes)."""
    base = spec.compile()
    n = cfg.n_segments
    for i in range(n):
        body = spec.body(f"seg{i}")
        ball = body.add_geom(name=f"seg{i}_payload", type=mujoco.mjtGeom.mjGEOM_SPHERE)
        ball.size = [dims.PAYLOAD_RADIUS, 0, 0]
        ball.pos = list(base.body(f"seg{i}").ipos)
        ball.mass = cfg.payload_kg / n
        ball.contype = 0
        ball.conaffinity = 0
        ball.rgba = [0.6, 0.1, 0.1, 1]


def build_model(cfg: RobotConfig) -> mujoco.MjModel:
    """Compiled CPU MuJoCo model for ``cfg``."""
    return build_spec(cfg).compile()


def model_xml(cfg: RobotConfig) -> str:
    """MJCF text of the robot (loads in plain ``mujoco`` and its viewer)."""
    spec = build_spec(cfg)
    spec.compile()
    return spec.to_xml()


@dataclasses.dataclass(frozen=True)
class ModelIndex:
    """Integer addresses into MjModel/MjData arrays, all numpy (static structure).

    Shapes: N = n_segments; leg axis 0 = left, 1 = right.
    """

    n_segments: int
    seg_body: np.ndarray  # (N,) body ids of segment backbones
    yaw_qpos: np.ndarray  # (N,) qpos addresses of yaw hinges
    roll_qpos: np.ndarray  # (N, 2)
    yaw_dof: np.ndarray  # (N,)
    roll_dof: np.ndarray  # (N, 2)
    yaw_act: np.ndarray  # (N,) actuator ids
    roll_act: np.ndarray  # (N, 2)
    foot_geom: np.ndarray  # (N, 2)
    touch_adr: np.ndarray  # (N, 2) sensordata addresses of foot touch sensors
    root_body: int

    @classmethod
    def from_model(cls, m: mujoco.MjModel, n_segments: int) -> ModelIndex:
        def jid(name):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

        def aid(name):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)

        n = n_segments
        yaw_j = [jid(f"seg{i}_yaw") for i in range(n)]
        roll_j = [[jid(f"seg{i}_{s}_roll") for s in LEG_SIDES] for i in range(n)]
        touch = [
            [m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"seg{i}_{s}_touch")] for s in LEG_SIDES]
            for i in range(n)
        ]
        root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"seg{(n - 1) // 2}")
        return cls(
            n_segments=n,
            seg_body=np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"seg{i}") for i in range(n)]),
            yaw_qpos=m.jnt_qposadr[yaw_j].astype(np.int32),
            roll_qpos=m.jnt_qposadr[np.array(roll_j)].astype(np.int32),
            yaw_dof=m.jnt_dofadr[yaw_j].astype(np.int32),
            roll_dof=m.jnt_dofadr[np.array(roll_j)].astype(np.int32),
            yaw_act=np.array([aid(f"seg{i}_yaw_servo") for i in range(n)], dtype=np.int32),
            roll_act=np.array([[aid(f"seg{i}_{s}_roll_servo") for s in LEG_SIDES] for i in range(n)], dtype=np.int32),
            foot_geom=np.array(
                [
                    [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"seg{i}_{s}_foot") for s in LEG_SIDES]
                    for i in range(n)
                ]
            ),
            touch_adr=np.array(touch, dtype=np.int32),
            root_body=root,
        )

"""The project's own Unitree A1 model, generated as MJCF from a parameter table.

The figures come from the public A1 description (Unitree's URDF as summarised for this
project); no third-party model file is read or vendored. `build_a1_xml` turns the table
into MJCF text and `build_model` compiles it together with a ground (see `env.terrain`).

Design choices, measured in `agile bench physics` (see README):
- Pyramidal friction cones with condim 3 on every contact: about 2x faster than elliptic
  cones with condim 6 at the same time step, and stable at dt = 5 ms with the Newton solver.
- The drive mapping of the paper (S3) is the actuator itself: a MuJoCo "general" actuator
  with fixed gain kp and affine bias (-kp*q - kd*qdot) produces exactly
  tau = kp*(ctrl - q) - kd*qdot, clamped to the torque limit, at every physics step.
  The policy only sets ctrl = theta0 + action_scale*a once per control step.
- Collisions happen only between the robot and the ground (contype/conaffinity bits), so
  a contact on a leg link always means that link touched the ground.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from agile_cli.choices import MOTORS
from agile_cli.robot.layout import JOINT_NAMES, LEG_END, LEG_SIDE, LEGS, NUM_JOINTS

# ---------------------------------------------------------------------------------------
# Parameter table (kg, m, kg*m^2, rad). Signs of per-leg offsets come from LEG_SIDE/LEG_END.
# ---------------------------------------------------------------------------------------
TRUNK_MASS = 4.713
TRUNK_COM = (0.0, 0.0041, -0.0005)  # 4.1 mm to the left: the real A1 is not symmetric
TRUNK_INERTIA = dict(ixx=0.0158533, iyy=0.0377999, izz=0.0456542, ixy=-3.66e-05, ixz=-6.11e-05, iyz=-2.75e-05)
TRUNK_BOX_HALF = (0.125, 0.04, 0.057)

HIP_X, HIP_Y = 0.183, 0.047  # hip joint position in the trunk frame (x front +, y left +)
HIP_MASS = 0.696
HIP_COM_X, HIP_COM_Y, HIP_COM_Z = 0.003311, 0.000635, 3.1e-05  # signs: x -front/+rear, y by side
HIP_INERTIA = (0.000807752, 0.00055293, 0.000468983)
HIP_CYL_RADIUS, HIP_CYL_HALF, HIP_CYL_Y = 0.04, 0.04, 0.055

THIGH_Y = 0.08505  # thigh body offset from hip, outward
THIGH_MASS = 1.013
THIGH_COM = (-0.003237, 0.022327, -0.027326)  # y sign: + for right legs, - for left legs
THIGH_INERTIA = (0.00555739, 0.00513936, 0.00133944)
THIGH_LENGTH, THIGH_RADIUS = 0.2, 0.015

CALF_MASS = 0.226
CALF_COM = (0.00472659, 0.0, -0.131975)
CALF_INERTIA = (0.00340344, 0.00339393, 3.54834e-05)
CALF_LENGTH, CALF_RADIUS = 0.2, 0.01
FOOT_RADIUS = 0.02
# The calf's collision capsule stops 5 cm above the foot centre. Ending it at the foot
# sphere (2 cm) made the shank tip touch the ground at every push-off (measured: 20% of
# steps, contact points 1.6 cm above the foot centre), which the knee-contact penalty of
# S2 then counted as knee collisions.
CALF_COLLISION_LENGTH = CALF_LENGTH - 0.05

JOINT_RANGE = {"hip": (-0.802851, 0.802851), "thigh": (-1.0472, 4.18879), "calf": (-2.69653, -0.916298)}
TORQUE_LIMIT = 33.5  # N*m, every joint: the motor's peak (stall) torque
JOINT_SPEED_LIMIT = 21.0  # rad/s, every joint: the motor's top (no-load) speed; used by the "a1" motor
# The A1 motor model (`DriveGains.motor = "a1"`): a DC motor at its voltage limit, whose torque
# in the direction of motion falls linearly from the peak at rest to zero at the top speed (both
# figures from Unitree's URDF, ../shared/reference/a1_facts.md), and whose braking torque
# (against the motion) is capped at the peak: the driver limits the current, and the torque with
# it, both ways. Its back-EMF acts as a damping of TORQUE_LIMIT / JOINT_SPEED_LIMIT.
BACK_EMF_DAMPING = TORQUE_LIMIT / JOINT_SPEED_LIMIT  # N*m*s/rad (1.595)
ARMATURE = 0.01
JOINT_DAMPING = 0.1  # passive, on top of the drive's kd; randomized by domain randomization
JOINT_FRICTIONLOSS = 0.0

STANDING_POSE = {"hip": 0.0, "thigh": 0.9, "calf": -1.8}  # theta0, every leg
STANDING_HEIGHT = 0.27  # trunk height above flat ground in the standing pose
SPAWN_CLEARANCE = 0.04  # spawned this much higher and dropped onto the ground

PHYSICS_DT = 0.005  # s, paper
FOOT_FRICTION = 0.8
GROUND_FRICTION = 1.0


def standing_joint_positions() -> np.ndarray:
    """theta0 in JOINT_NAMES order."""
    return np.array([STANDING_POSE[name.split("_")[1]] for name in JOINT_NAMES])


@dataclass(frozen=True)
class DriveGains:
    """Scalar gains of the loose-neighbourhood drive mapping (paper S3)."""

    kp: float = 20.0
    kd: float = 0.5
    # "ideal": the full torque limit at any joint speed. "a1": the torque-speed envelope of the
    # A1 motor (`torque_bounds`), evaluated inside MuJoCo at every physics step with two
    # actuators per joint: the drive, kp*(ctrl - q) - kd*qdot + b*qdot clamped to +-TORQUE_LIMIT,
    # and the back-EMF, -b*qdot (b = BACK_EMF_DAMPING); the joint's actuatorfrcrange clamps their
    # sum, the net motor torque, to +-TORQUE_LIMIT, which caps braking at the peak. Inside the
    # envelope the torque is the ideal drive's. The torque sensors read the net motor torque.
    motor: str = "ideal"

    @property
    def back_emf(self) -> float:
        """The motor's back-EMF damping (0 for the ideal motor)."""
        if self.motor not in MOTORS:
            raise ValueError(f"motor: unknown motor {self.motor!r}; choose one of {', '.join(MOTORS)}")
        return BACK_EMF_DAMPING if self.motor == "a1" else 0.0


def torque_bounds(joint_vel: np.ndarray, motor: str) -> tuple[np.ndarray, np.ndarray]:
    """(lowest, highest) net motor torque at joint speed `joint_vel` (rad/s, any shape): +-TORQUE_LIMIT
    for the ideal motor; for the A1 motor the torque along the motion falls to zero at
    JOINT_SPEED_LIMIT, the braking torque against it stays within the peak."""
    v = np.asarray(joint_vel, dtype=float)
    b = DriveGains(motor=motor).back_emf
    return -TORQUE_LIMIT + b * np.maximum(-v, 0.0), TORQUE_LIMIT - b * np.maximum(v, 0.0)


@dataclass(frozen=True)
class SolverSettings:
    """Contact and solver settings; defaults chosen by `agile bench physics`."""

    cone: str = "pyramidal"
    condim: int = 3
    iterations: int = 20
    ls_iterations: int = 10
    integrator: str = "implicitfast"
    impratio: float = 1.0
    disable_warmstart: bool = False


@dataclass(frozen=True)
class Ground:
    """What the robot stands on. Produced by `env.terrain.make_ground`.

    kind "plane": an infinite plane. kind "tiles": a grid of flat boxes with per-tile
    friction (`tile_friction`, nrow x ncol) spanning [-half_x, half_x] x [-half_y, half_y].
    kind "boxes": static boxes (`boxes`, rows x, y, z, half x, half y, half z, pitch about y
    in rad), over a plane at z = 0 if `with_plane`; `heights` (nrow x ncol, metres, row 0 at
    y = -half_y) samples the surface for spawn heights.
    No kind is a MuJoCo height field: its collider lets small spheres (the A1's 2 cm feet)
    sink in (google-deepmind/mujoco#2883; the measurement is in docs/measurements.md).
    """

    kind: str = "plane"
    friction: float = GROUND_FRICTION
    heights: np.ndarray | None = None
    half_x: float = 10.0
    half_y: float = 10.0
    tile_friction: np.ndarray | None = None
    boxes: np.ndarray | None = None
    with_plane: bool = False
    solref: tuple[float, float] = (0.02, 1.0)
    solimp: tuple[float, float, float] = (0.9, 0.95, 0.001)


def _vec(v) -> str:
    return " ".join(f"{x:.9g}" for x in v)


def _leg_xml(leg: str, symmetric: bool) -> str:
    s, e = LEG_SIDE[leg], LEG_END[leg]
    lo = {k: v for k, v in JOINT_RANGE.items()}
    hip_com = (-e * HIP_COM_X, s * HIP_COM_Y, HIP_COM_Z)
    thigh_com = (THIGH_COM[0], -s * THIGH_COM[1], THIGH_COM[2])
    del symmetric  # every leg is already the exact mirror of its partner
    return f"""
      <body name="{leg}_hip" pos="{_vec((e * HIP_X, s * HIP_Y, 0))}">
        <inertial pos="{_vec(hip_com)}" mass="{HIP_MASS}" diaginertia="{_vec(HIP_INERTIA)}"/>
        <joint name="{leg}_hip" class="abduction" range="{_vec(lo['hip'])}"/>
        <geom name="{leg}_hip" class="collision" type="cylinder" size="{HIP_CYL_RADIUS} {HIP_CYL_HALF}"
              pos="0 {s * HIP_CYL_Y:.9g} 0" zaxis="0 1 0"/>
        <body name="{leg}_thigh" pos="0 {s * THIGH_Y:.9g} 0">
          <inertial pos="{_vec(thigh_com)}" mass="{THIGH_MASS}" diaginertia="{_vec(THIGH_INERTIA)}"/>
          <joint name="{leg}_thigh" class="pitch" range="{_vec(lo['thigh'])}"/>
          <geom name="{leg}_thigh" class="collision" type="capsule" size="{THIGH_RADIUS}"
                fromto="0 0 0 0 0 {-THIGH_LENGTH}"/>
          <body name="{leg}_calf" pos="0 0 {-THIGH_LENGTH}">
            <inertial pos="{_vec(CALF_COM)}" mass="{CALF_MASS}" diaginertia="{_vec(CALF_INERTIA)}"/>
            <joint name="{leg}_calf" class="pitch" range="{_vec(lo['calf'])}"/>
            <geom name="{leg}_calf" class="collision" type="capsule" size="{CALF_RADIUS}"
                  fromto="0 0 0 0 0 {-CALF_COLLISION_LENGTH}"/>
            <body name="{leg}_foot" pos="0 0 {-CALF_LENGTH}">
              <geom name="{leg}_foot" class="collision" type="sphere" size="{FOOT_RADIUS}"
                    friction="{FOOT_FRICTION} 0.02 0.01" mass="0"/>
              <site name="{leg}_foot" size="{FOOT_RADIUS}"/>
            </body>
          </body>
        </body>
      </body>"""


def ground_xml(ground: Ground) -> str:
    """Worldbody xml of the ground. Ground geoms have priority 1 so their
    friction and softness, not the feet's, decide every contact (what randomization varies)."""
    common = (
        f'class="ground" friction="{ground.friction} 0.005 0.0001" '
        f'solref="{_vec(ground.solref)}" solimp="{_vec(ground.solimp)}"'
    )
    if ground.kind == "plane":
        return f'<geom name="floor" type="plane" size="0 0 0.05" {common}/>'
    if ground.kind == "boxes":
        geoms = ['<geom name="floor" type="plane" size="0 0 0.05" ' + common + "/>"] if ground.with_plane else []
        for i, (x, y, z, hx, hy, hz, pitch) in enumerate(np.asarray(ground.boxes, dtype=float)):
            geoms.append(f'<geom name="block_{i}" type="box" size="{hx:.9g} {hy:.9g} {hz:.9g}" pos="{x:.9g} {y:.9g} {z:.9g}" '
                         f'euler="0 {pitch:.9g} 0" {common}/>')
        return "\n    ".join(geoms)
    if ground.kind == "tiles":
        f = np.asarray(ground.tile_friction, dtype=float)
        nr, nc = f.shape
        tx, ty = 2 * ground.half_x / nc, 2 * ground.half_y / nr
        geoms = []
        for r in range(nr):
            for c in range(nc):
                x = -ground.half_x + (c + 0.5) * tx
                y = -ground.half_y + (r + 0.5) * ty
                geoms.append(
                    f'<geom name="tile_{r}_{c}" type="box" size="{tx / 2:.9g} {ty / 2:.9g} 0.05" '
                    f'pos="{x:.9g} {y:.9g} -0.05" class="ground" friction="{f[r, c]:.9g} 0.005 0.0001" '
                    f'solref="{_vec(ground.solref)}" solimp="{_vec(ground.solimp)}"/>'
                )
        return "\n    ".join(geoms)
    raise ValueError(f"ground.kind: unknown ground kind {ground.kind!r} (plane, boxes, tiles)")


def build_a1_xml(
    ground: Ground | None = None,
    *,
    gains: DriveGains = DriveGains(),
    solver: SolverSettings = SolverSettings(),
    symmetric: bool = False,
    leg_distance_sensors: bool = False,
    timestep: float = PHYSICS_DT,
) -> str:
    """MJCF text of the A1 on `ground`.

    symmetric=True moves the trunk COM onto the sagittal plane and drops the inertia
    products that change sign under y -> -y (Ixy, Iyz): the exactly mirror-symmetric
    variant on which the mirror maps are an exact symmetry of the physics.
    leg_distance_sensors=True appends the LEG_DISTANCE_PAIRS sensors (evaluation only).
    """
    ground = ground or Ground()
    com = (TRUNK_COM[0], 0.0, TRUNK_COM[2]) if symmetric else TRUNK_COM
    it = dict(TRUNK_INERTIA)
    if symmetric:
        it["ixy"] = it["iyz"] = 0.0
    fullinertia = _vec((it["ixx"], it["iyy"], it["izz"], it["ixy"], it["ixz"], it["iyz"]))
    ground_geoms = ground_xml(ground)
    legs = "".join(_leg_xml(leg, symmetric) for leg in LEGS)
    kp, kd = gains.kp, gains.kd
    actuators = "\n    ".join(
        f'<general name="{n}" joint="{n}" gainprm="{kp}" biastype="affine" biasprm="0 {-kp} {-kd}"/>'
        for n in JOINT_NAMES
    )
    if gains.back_emf:
        actuators += "\n    " + back_emf_actuators_xml(gains.back_emf)
    sensors = sensors_xml(leg_distance_sensors)
    net_limit = f' actuatorfrcrange="{-TORQUE_LIMIT} {TORQUE_LIMIT}"' if gains.back_emf else ""
    flags = '<flag warmstart="disable"/>' if solver.disable_warmstart else ""
    return f"""<mujoco model="agile_a1">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="{solver.integrator}" cone="{solver.cone}"
          iterations="{solver.iterations}" ls_iterations="{solver.ls_iterations}" impratio="{solver.impratio}">
    {flags}
  </option>
  <size memory="2M"/>
  <default>
    <joint type="hinge" armature="{ARMATURE}" damping="{JOINT_DAMPING}" frictionloss="{JOINT_FRICTIONLOSS}"{net_limit}/>
    <default class="abduction"><joint axis="1 0 0"/></default>
    <default class="pitch"><joint axis="0 1 0"/></default>
    <default class="collision"><geom contype="1" conaffinity="0" condim="{solver.condim}" group="3"/></default>
    <default class="ground"><geom contype="0" conaffinity="1" condim="{solver.condim}" priority="1"/></default>
    <general forcelimited="true" forcerange="{-TORQUE_LIMIT} {TORQUE_LIMIT}" ctrllimited="false" gaintype="fixed"/>
  </default>
  <worldbody>
    {ground_geoms}
    <body name="trunk" pos="0 0 {STANDING_HEIGHT + SPAWN_CLEARANCE}">
      <freejoint name="root"/>
      <inertial pos="{_vec(com)}" mass="{TRUNK_MASS}" fullinertia="{fullinertia}"/>
      <geom name="trunk" class="collision" type="box" size="{_vec(TRUNK_BOX_HALF)}"/>
      <site name="imu"/>{legs}
    </body>
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
  <sensor>
{sensors}
  </sensor>
</mujoco>
"""


def back_emf_actuators_xml(back_emf: float) -> str:
    """The A1 motor's back-EMF, one actuator per joint after the 12 drives: -back_emf*qdot, not
    clamped itself (the joint's actuatorfrcrange clamps the drive and it together)."""
    return "\n    ".join(f'<general name="{n}_back_emf" joint="{n}" gainprm="0" biastype="affine" '
                         f'biasprm="0 0 {-back_emf}" forcelimited="false"/>' for n in JOINT_NAMES)


# Sensor block layout, in this order; SENSOR_SLICES gives the slices of each group.
CONTACT_LINKS = ("hip", "thigh", "calf", "foot")  # one "found" contact sensor per leg link


def _contact(name: str, body: str) -> str:
    return f'<contact name="{name}" body1="{body}" data="found" num="1"/>'


def _sensor_rows() -> list[tuple[str, str, int]]:
    """(name, MJCF element, width) of every sensor."""
    rows = [("trunk_contact", _contact("trunk_contact", "trunk"), 1)]
    rows += [(f"{leg}_{link}_contact", _contact(f"{leg}_{link}_contact", f"{leg}_{link}"), 1)
             for link in CONTACT_LINKS for leg in LEGS]
    # the net motor torque on the joint (all its actuators, after the joint's clamp); with the
    # ideal motor, the drive's force itself
    rows += [(f"{n}_torque", f'<jointactuatorfrc name="{n}_torque" joint="{n}"/>', 1) for n in JOINT_NAMES]
    rows += [(f"{leg}_foot_pos", f'<framepos name="{leg}_foot_pos" objtype="site" objname="{leg}_foot" '
              f'reftype="xbody" refname="trunk"/>', 3) for leg in LEGS]
    rows += [(f"{leg}_foot_vel", f'<framelinvel name="{leg}_foot_vel" objtype="site" objname="{leg}_foot"/>', 3)
             for leg in LEGS]
    return rows


# Leg-leg proximity, for the evaluation of Fig. 1A only. The robot's links collide with the
# ground alone (contype/conaffinity), so crossing legs would pass through each other
# unseen; these sensors measure, without any force, the distance between the thigh and
# calf capsules of the front and the rear leg of each side (<= 0: the capsules touch).
LEG_DISTANCE_CUTOFF = 0.1  # m; larger distances read as the cutoff
LEG_DISTANCE_PAIRS: tuple[tuple[str, str], ...] = tuple(
    (f"{front}_{a}", f"{rear}_{b}")
    for front, rear in (("FR", "RR"), ("FL", "RL")) for a in ("thigh", "calf") for b in ("thigh", "calf")
)


def _leg_distance_rows() -> list[tuple[str, str, int]]:
    return [(f"{g1}_{g2}_distance", f'<distance name="{g1}_{g2}_distance" geom1="{g1}" geom2="{g2}" '
             f'cutoff="{LEG_DISTANCE_CUTOFF}"/>', 1) for g1, g2 in LEG_DISTANCE_PAIRS]


def sensors_xml(leg_distance_sensors: bool = False) -> str:
    rows = _sensor_rows() + (_leg_distance_rows() if leg_distance_sensors else [])
    return "\n".join(f"    {xml}" for _, xml, _ in rows)


def _sensor_slices() -> dict[str, slice]:
    out, i = {}, 0
    groups = {
        "trunk_contact": 1, "hip_contact": 4, "thigh_contact": 4, "calf_contact": 4, "foot_contact": 4,
        "torque": 12, "foot_pos": 12, "foot_vel": 12,
    }
    for name, width in groups.items():
        out[name] = slice(i, i + width)
        i += width
    assert i == sum(w for _, _, w in _sensor_rows())
    return out


SENSOR_SLICES: dict[str, slice] = _sensor_slices()
"""Slices of `MjData.sensordata` (per physics step) by quantity. foot_pos is in the trunk
frame (reftype "xbody"; "body" would be the trunk's inertial frame), foot_vel in the world."""
_BASE_SENSORS = SENSOR_SLICES["foot_vel"].stop
LEG_DISTANCE_SLICE = slice(_BASE_SENSORS, _BASE_SENSORS + len(LEG_DISTANCE_PAIRS))
"""Where the leg-distance sensors are, in a model built with leg_distance_sensors=True."""


def build_model(
    ground: Ground | None = None,
    *,
    gains: DriveGains = DriveGains(),
    solver: SolverSettings = SolverSettings(),
    symmetric: bool = False,
    leg_distance_sensors: bool = False,
    timestep: float = PHYSICS_DT,
) -> mujoco.MjModel:
    """Compile the A1 on `ground` into an MjModel."""
    model = mujoco.MjModel.from_xml_string(build_a1_xml(ground or Ground(), gains=gains, solver=solver, symmetric=symmetric,
                                                        leg_distance_sensors=leg_distance_sensors, timestep=timestep))
    # The motor's back-EMF compensation inside the clamp (see DriveGains.motor), set after
    # compiling: MJCF reads a positive velocity bias as a damping ratio, not as a gain.
    model.actuator_biasprm[:NUM_JOINTS, 2] = -gains.kd + gains.back_emf
    return model


def standing_qpos(model: mujoco.MjModel) -> np.ndarray:
    """qpos of the standing pose, trunk at the spawn height above z = 0."""
    q = np.zeros(model.nq)
    q[2] = STANDING_HEIGHT + SPAWN_CLEARANCE
    q[3] = 1.0
    q[7:19] = standing_joint_positions()
    return q

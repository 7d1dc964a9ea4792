"""Another description of the A1, from a user's MJCF file (`agile evaluate RUN --robot FILE.xml`).

The standard check before deployment: run the trained controller on a model of the robot it
was not trained on. `build_description_model` turns an A1 description written by someone
else (e.g. one derived from Unitree's URDF) into a model the project's env can drive:

- its 12 hinge joints are matched by name to the project's (`robot.layout.JOINT_NAMES`:
  "FR_hip" matches FR_hip or FR_hip_joint, any case), checked against the project's joint
  axes, renamed to the project's names, and its legs put in the project's order, so the
  state layout (qpos[7:19]) is the project's;
- kept from the file: its timestep, solver and contact settings, joint damping, friction
  loss, armature, ranges, masses, inertias and collision shapes;
- replaced: its actuators by the drive a deployment sets on the motors (the controller's
  kp / kd / torque limit, `robot.a1.DriveGains`, with the A1 motor's back-EMF actuators and
  net-torque clamp when `motor = "a1"`; the file's joint damping stays the file's), its sensors by the project's
  (`robot.a1.SENSOR_SLICES`), its floor by the project's ground; its keyframes go.
  The foot sphere of each calf (the lowest collision sphere under it) moves into a welded
  child body `<leg>_foot` (same place, same mass) so that foot contacts and knee contacts
  are told apart, as in the project's model.

The ground decides friction and softness, as in training (`robot.a1.ground_xml`): its geoms get
a priority above every geom of the file, so MuJoCo takes the ground's friction, solref and
solimp on every contact (with equal priorities it would take the larger friction, and a foot of
friction 0.8 would turn the slippery floor's 0.2 and the tiles' 0.15-0.35 into 0.8; a file
whose feet have priority >= 1 would decide them alone). Its condim is the largest of the file's
geoms that touch the ground, so the file's contact dimensionality is kept (with unequal
priorities MuJoCo takes the higher geom's condim).
`describe_differences` lists what differs from the training model, and `contact_friction` the
friction a foot meets on each ground.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from agile_cli.errors import AgileError
from agile_cli.robot import a1
from agile_cli.robot.layout import JOINT_NAMES, LEG_JOINTS, LEGS, NUM_JOINTS

# the project's joint axes in the trunk frame at the zero pose (legs straight down)
PROJECT_AXES = {"hip": (1.0, 0.0, 0.0), "thigh": (0.0, 1.0, 0.0), "calf": (0.0, 1.0, 0.0)}
AXIS_TOLERANCE = 0.99  # cosine between the file's and the project's axis
SECOND_DESCRIPTION = Path(__file__).with_name("descriptions") / "a1_independent.xml"
"""The project's second, independently written A1 description (tests, README example)."""


class RobotFileError(AgileError):
    """A robot description that cannot stand in for the A1; the message names the file and what is missing."""


def read_spec(path: Path) -> mujoco.MjSpec:
    path = Path(path)
    if not path.is_file():
        raise RobotFileError(f"{path}: robot description not found")
    try:
        return mujoco.MjSpec.from_file(str(path))
    except (ValueError, mujoco.FatalError) as e:  # MuJoCo's parser and compiler errors
        raise RobotFileError(f"{path}: not a valid MJCF file: {str(e).strip().splitlines()[0]}") from None


def file_timestep(path: Path) -> float:
    """The physics time step the file asks for (its <option timestep>)."""
    return float(read_spec(path).option.timestep)


def build_description_model(path: Path, ground: a1.Ground | None = None, *, gains: a1.DriveGains = a1.DriveGains(),
                            leg_distance_sensors: bool = False) -> mujoco.MjModel:
    """The A1 of `path` on `ground`, driven and sensed as the project's model (module docstring).
    leg_distance_sensors: the evaluation's leg-leg distance sensors (`robot.a1.LEG_DISTANCE_PAIRS`),
    between the first collision geom of each thigh and calf."""
    path = Path(path)
    xml = description_xml(path, ground or a1.Ground(), gains, leg_distance_sensors)
    try:
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as e:
        raise RobotFileError(f"{path}: does not compile with the project's drive and sensors: "
                             f"{str(e).strip().splitlines()[0]}") from None
    model.actuator_biasprm[:NUM_JOINTS, 2] = -gains.kd + gains.back_emf  # as a1.build_model: a velocity gain
    return model


def description_xml(path: Path, ground: a1.Ground, gains: a1.DriveGains, leg_distance_sensors: bool = False) -> str:
    """MJCF text of the file's A1 made drivable as the project's model: checks, then edits
    through MjSpec, then the leg order and the project's parts on the XML tree."""
    spec = read_spec(path)
    trunk = _free_trunk(spec, path)
    joints = _match_joints(spec, trunk, path)
    _check_chain_and_axes(spec, joints, trunk, path)
    for element in [*spec.actuators, *spec.sensors, *spec.keys]:  # they name the file's joints
        spec.delete(element)
    _rename(spec, trunk, joints)
    _separate_feet(spec, path)
    for geom in list(spec.worldbody.geoms):  # the file's floor: the project's ground replaces it
        spec.delete(geom)
    ground_contact = _ground_contact(spec)
    base = Path(spec.modelfiledir or path.parent)
    for attr in ("meshdir", "texturedir"):  # assets keep working from the rewritten text
        setattr(spec, attr, str((base / (getattr(spec, attr) or "")).resolve()) + os.sep)
    root = ET.fromstring(spec.to_xml())
    _order_legs(root)
    _append_project_parts(root, ground, gains, leg_distance_sensors, *ground_contact)
    return ET.tostring(root, encoding="unicode")


def _ground_contact(spec: mujoco.MjSpec) -> tuple[int, int]:
    """(priority, condim) of the project's ground in this file (module docstring): above every
    geom's priority, and the largest condim among the geoms that collide with it (contype bit 1)."""
    geoms = list(spec.geoms)
    priority = max((int(g.priority) for g in geoms), default=0) + 1
    condim = max((int(g.condim) for g in geoms if int(g.contype) & 1), default=a1.SolverSettings().condim)
    return priority, condim


# ------------------------------------------------------------------ checks and edits
def _free_trunk(spec: mujoco.MjSpec, path: Path):
    free = [j for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_FREE]
    if len(free) != 1 or free[0].parent.parent.name != "world":
        found = f"{len(free)} free joints" if len(free) != 1 else f"a free joint on {free[0].parent.name!r}, not on a body of the worldbody"
        raise RobotFileError(f"{path}: no free-floating trunk (a body of the worldbody with a free joint); found {found}")
    return free[0].parent


def _candidates(name: str) -> tuple[str, ...]:
    return (name.lower(), f"{name.lower()}_joint")


def _match_joints(spec: mujoco.MjSpec, trunk, path: Path) -> dict[str, object]:
    """Project joint name -> the file's hinge joint of that name."""
    hinges = [j for j in spec.joints if j.type != mujoco.mjtJoint.mjJNT_FREE]
    by_name = {j.name.lower(): j for j in hinges}
    matched, missing = {}, []
    for name in JOINT_NAMES:
        joint = next((by_name[c] for c in _candidates(name) if c in by_name), None)
        if joint is None:
            missing.append(f"{name} (or {name}_joint)")
        else:
            matched[name] = joint
    if missing:
        raise RobotFileError(f"{path}: no joint for {', '.join(missing)}; its joints: "
                             f"{', '.join(j.name or '(unnamed)' for j in hinges) or 'none'}")
    extra = [j.name or "(unnamed)" for j in hinges if all(j is not m for m in matched.values())]
    if extra:
        raise RobotFileError(f"{path}: joints {', '.join(extra)} are not among the A1's 12 ({', '.join(JOINT_NAMES)})")
    wrong = [n for n, j in matched.items() if j.type != mujoco.mjtJoint.mjJNT_HINGE]
    if wrong:
        raise RobotFileError(f"{path}: joints {', '.join(wrong)} are not hinges")
    return matched


def _check_chain_and_axes(spec: mujoco.MjSpec, joints: dict, trunk, path: Path) -> None:
    """Each leg is trunk -> hip -> thigh -> calf, one joint per body, with the project's axes."""
    for leg in LEGS:
        parent = trunk
        for part in LEG_JOINTS:
            body = joints[f"{leg}_{part}"].parent
            if body.parent.name != parent.name:
                raise RobotFileError(f"{path}: the body of joint {leg}_{part} ({body.name!r}) is not a child of "
                                     f"{parent.name!r}; expected the chain trunk -> hip -> thigh -> calf")
            if len(body.joints) != 1:
                raise RobotFileError(f"{path}: body {body.name!r} has {len(body.joints)} joints, expected one ({leg}_{part})")
            parent = body
    model = _compile(spec, path)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    trunk_rot = data.xmat[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, trunk.name)].reshape(3, 3)
    for name, joint in joints.items():
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint.name)
        axis = trunk_rot.T @ data.xaxis[jid]
        want = np.array(PROJECT_AXES[name.split("_")[1]])
        if float(axis @ want) < AXIS_TOLERANCE:
            raise RobotFileError(f"{path}: joint {joint.name} turns about {np.round(axis, 3).tolist()} in the trunk frame, "
                                 f"the project's {name} about {want.tolist()}; the controller needs the same joint conventions")


def _compile(spec: mujoco.MjSpec, path: Path) -> mujoco.MjModel:
    try:
        return spec.copy().compile()
    except (ValueError, mujoco.FatalError) as e:
        raise RobotFileError(f"{path}: does not compile: {str(e).strip().splitlines()[0]}") from None


def _free_name(elements, name: str, keep) -> None:
    """Rename any element called `name` other than `keep`, so `keep` can take the name."""
    for e in elements:
        if e.name == name and e is not keep:
            e.name = f"{name}_file"


def _rename(spec: mujoco.MjSpec, trunk, joints: dict) -> None:
    _free_name(spec.bodies, "trunk", trunk)
    trunk.name = "trunk"
    for name, joint in joints.items():
        _free_name(spec.joints, name, joint)
        joint.name = name
        body = joint.parent
        _free_name(spec.bodies, name, body)
        body.name = name
        if name.endswith(("_thigh", "_calf")):  # the link's geom the leg-distance sensors measure from
            shapes = [g for g in body.geoms if g.contype or g.conaffinity]
            shape = next((g for g in shapes if g.type != mujoco.mjtGeom.mjGEOM_SPHERE), shapes[0] if shapes else None)
            if shape is not None:
                _free_name(spec.geoms, name, shape)
                shape.name = name


def _separate_feet(spec: mujoco.MjSpec, path: Path) -> None:
    """Give each leg a `<leg>_foot` body holding its foot sphere (geom `<leg>_foot`) and a site there."""
    model = _compile(spec, path)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    for leg in LEGS:
        calf_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_calf")
        subtree = [b for b in range(model.nbody) if _descends(model, b, calf_id)]
        spheres = [g for g in range(model.ngeom) if model.geom_bodyid[g] in subtree
                   and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE
                   and (model.geom_contype[g] or model.geom_conaffinity[g])]
        if not spheres:
            raise RobotFileError(f"{path}: no collision sphere (foot) under {leg}_calf")
        foot = min(spheres, key=lambda g: data.geom_xpos[g, 2])  # legs hang straight down at the zero pose
        rot = data.xmat[calf_id].reshape(3, 3)
        local = rot.T @ (data.geom_xpos[foot] - data.xpos[calf_id])
        source = spec.geoms[foot]  # spec and model list geoms in the same order
        owner = source.parent
        calf = spec.body(f"{leg}_calf")
        if owner.name == calf.name:  # the sphere is part of the calf: move it into its own welded body
            body = calf.add_body(name=f"{leg}_foot", pos=local)
            _free_name(spec.geoms, f"{leg}_foot", None)
            copy = body.add_geom()
            for attr in GEOM_ATTRIBUTES:
                setattr(copy, attr, getattr(source, attr))
            copy.pos = [0.0, 0.0, 0.0]
            copy.name = f"{leg}_foot"
            if calf.explicitinertial:  # the calf's own inertial already counts the foot: keep the mass where it is
                copy.mass, copy.density = 0.0, 0.0
            spec.delete(source)
            site_body, site_pos = body, [0.0, 0.0, 0.0]
        else:
            _free_name(spec.bodies, f"{leg}_foot", owner)
            owner.name = f"{leg}_foot"
            _free_name(spec.geoms, f"{leg}_foot", source)
            source.name = f"{leg}_foot"
            site_body, site_pos = owner, list(source.pos)
        _free_name(spec.sites, f"{leg}_foot", None)
        site_body.add_site(name=f"{leg}_foot", pos=site_pos, size=[a1.FOOT_RADIUS, 0, 0])


GEOM_ATTRIBUTES = ("type", "size", "quat", "friction", "condim", "contype", "conaffinity", "priority", "solref",
                   "solimp", "solmix", "margin", "gap", "group", "rgba", "mass", "density", "material")


def _descends(model: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = model.body_parentid[body]
    return False


def _order_legs(root: ET.Element) -> None:
    """Put the trunk's leg subtrees in the project's leg order (the state layout follows the tree)."""
    trunk = next(b for b in root.iter("body") if b.get("name") == "trunk")
    children = list(trunk)
    hips = {c.get("name"): c for c in children if c.tag == "body" and c.get("name") in {f"{leg}_hip" for leg in LEGS}}
    first = min(children.index(h) for h in hips.values())
    for h in hips.values():
        trunk.remove(h)
    for i, leg in enumerate(LEGS):
        trunk.insert(first + i, hips[f"{leg}_hip"])


GROUND_CLASS = "agile_ground"  # a default class of our own: the file may have one called "ground"


def _append_project_parts(root: ET.Element, ground: a1.Ground, gains: a1.DriveGains, leg_distance_sensors: bool,
                          ground_priority: int, ground_condim: int) -> None:
    """The project's ground (a default class and geoms), drive and sensors."""
    default = root.find("default")
    if default is None:
        default = ET.SubElement(root, "default")
        root.remove(default)
        root.insert(0, default)
    ET.SubElement(ET.SubElement(default, "default", {"class": GROUND_CLASS}), "geom",
                  {"contype": "0", "conaffinity": "1", "condim": str(ground_condim),
                   "priority": str(ground_priority)})
    worldbody = root.find("worldbody")
    for i, geom in enumerate(ET.fromstring(f"<w>{a1.ground_xml(ground)}</w>")):
        geom.set("class", GROUND_CLASS)
        worldbody.insert(i, geom)
    for tag in ("actuator", "sensor"):
        for old in root.findall(tag):
            root.remove(old)
    actuator = ET.SubElement(root, "actuator")
    for name in JOINT_NAMES:
        ET.SubElement(actuator, "general", {
            "name": name, "joint": name, "gaintype": "fixed", "gainprm": f"{gains.kp}", "biastype": "affine",
            "biasprm": f"0 {-gains.kp} {-gains.kd}", "forcelimited": "true",
            "forcerange": f"{-a1.TORQUE_LIMIT} {a1.TORQUE_LIMIT}", "ctrllimited": "false"})
    if gains.back_emf:  # the A1 motor, as in robot.a1: back-EMF actuators, the net torque clamped per joint
        for element in ET.fromstring(f"<a>{a1.back_emf_actuators_xml(gains.back_emf)}</a>"):
            element.set("ctrllimited", "false")
            actuator.append(element)
        for joint in root.iter("joint"):
            if joint.get("name") in JOINT_NAMES:
                joint.set("actuatorfrclimited", "true")
                joint.set("actuatorfrcrange", f"{-a1.TORQUE_LIMIT} {a1.TORQUE_LIMIT}")
    root.append(ET.fromstring(f"<sensor>{a1.sensors_xml(leg_distance_sensors)}</sensor>"))


# ------------------------------------------------------------------ what differs
def describe_differences(model: mujoco.MjModel, reference: mujoco.MjModel) -> list[dict[str, str]]:
    """Rows (quantity, training model, this description) of the figures a transfer depends on."""
    rows: list[dict[str, str]] = []

    def add(quantity: str, ref, mine, fmt: str = "{:.4g}") -> None:
        f = (lambda v: fmt.format(v) if isinstance(v, (float, int, np.floating)) else str(v))
        rows.append({"quantity": quantity, "training model": f(ref), "this description": f(mine),
                     "differs": "yes" if f(ref) != f(mine) else ""})

    cones = {0: "pyramidal", 1: "elliptic"}
    add("timestep (s)", reference.opt.timestep, model.opt.timestep)
    add("friction cone", cones[int(reference.opt.cone)], cones[int(model.opt.cone)])
    add("impratio", reference.opt.impratio, model.opt.impratio)
    add("solver iterations", reference.opt.iterations, model.opt.iterations)
    add("total mass (kg)", float(reference.body_mass.sum()), float(model.body_mass.sum()))
    for part in ("trunk", "hip", "thigh", "calf"):
        names = ["trunk"] if part == "trunk" else [f"{leg}_{part}" for leg in LEGS]
        add(f"{part} mass (kg{', mean of 4' if part != 'trunk' else ''})",
            _mean_body(reference, names, "body_mass"), _mean_body(model, names, "body_mass"))
    add("trunk inertia (kg m^2, principal)", _inertia(reference), _inertia(model))
    for part in LEG_JOINTS:
        for field, label in (("dof_damping", "damping (N m s/rad)"), ("dof_frictionloss", "friction loss (N m)"),
                             ("dof_armature", "armature (kg m^2)")):
            add(f"{part} joint {label}", _mean_dof(reference, part, field), _mean_dof(model, part, field))
    for part in ("trunk", "hip", "thigh", "calf", "foot"):
        add(f"{part} collision geoms", _geoms(reference, part), _geoms(model, part))
    add("foot contact condim", _foot(reference, "geom_condim"), _foot(model, "geom_condim"))
    add("foot friction", _foot(reference, "geom_friction"), _foot(model, "geom_friction"))
    return rows


def contact_friction(model: mujoco.MjModel, foot: str = "FR_foot") -> tuple[float, float]:
    """(lowest, highest) sliding friction of a contact between `foot` and the ground's geoms
    (the world body's), by MuJoCo's rule: the geom of higher priority decides, equal priorities
    take the larger (`tests/robot/test_description.py` checks the rule against MuJoCo's contacts)."""
    f = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, foot)
    ground = np.flatnonzero((model.geom_bodyid == 0) & ((model.geom_conaffinity & model.geom_contype[f]) != 0))
    foot_priority, foot_friction = model.geom_priority[f], model.geom_friction[f, 0]
    g_priority, g_friction = model.geom_priority[ground], model.geom_friction[ground, 0]
    mixed = np.where(g_priority > foot_priority, g_friction,
                     np.where(g_priority < foot_priority, foot_friction, np.maximum(g_friction, foot_friction)))
    return float(mixed.min()), float(mixed.max())


def describe_ground_friction(models: dict[str, tuple[mujoco.MjModel, mujoco.MjModel]]) -> list[dict[str, str]]:
    """Rows like `describe_differences`'s: per terrain (name -> (this model, training model) on
    that ground), the friction a foot meets there, lowest-highest over the ground's geoms."""
    rows = []
    for terrain, (model, reference) in models.items():
        text = ["{:.3g}".format(lo) if abs(hi - lo) < 1e-9 else f"{lo:.3g}-{hi:.3g}"
                for lo, hi in (contact_friction(reference), contact_friction(model))]
        rows.append({"quantity": f"foot-ground friction on {terrain}", "training model": text[0],
                     "this description": text[1], "differs": "yes" if text[0] != text[1] else ""})
    return rows


def _mean_body(model, names, field) -> float:
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in names]
    return float(np.mean(getattr(model, field)[ids]))


def _inertia(model) -> str:
    return " ".join(f"{v:.4g}" for v in model.body_inertia[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "trunk")])


def _mean_dof(model, part, field) -> float:
    dofs = [model.jnt_dofadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{leg}_{part}")] for leg in LEGS]
    return float(np.mean(getattr(model, field)[dofs]))


GEOM_TYPES = {int(t): name.removeprefix("mjGEOM_").lower() for name, t in mujoco.mjtGeom.__members__.items()}


def _geoms(model, part) -> str:
    """Collision geoms of the link (the FR leg's for a leg link), by type."""
    name = "trunk" if part == "trunk" else f"FR_{part}"
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    types = [GEOM_TYPES[int(model.geom_type[g])] for g in range(model.ngeom)
             if model.geom_bodyid[g] == body and (model.geom_contype[g] or model.geom_conaffinity[g])]
    return ", ".join(f"{types.count(t)} {t}" for t in sorted(set(types))) or "none"


def _foot(model, field):
    value = getattr(model, field)[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "FR_foot")]
    return int(value) if np.ndim(value) == 0 else f"{float(value[0]):.3g}"

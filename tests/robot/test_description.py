"""Another description of the A1 from an MJCF file (`agile evaluate --robot`, issue 21).

The loader is checked against the one case whose answer is known exactly: the training model
itself, written as a file (and again with its legs in another order and its joints renamed
the URDF way), must drive bit for bit as the training model. Then the project's second,
independently written description: what is kept from it, that it stands, and the refusals."""

import re

import mujoco
import numpy as np
import pytest

from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.evaluation.suite import SuiteError, variant_label, with_robot
from agile_cli.robot import a1
from agile_cli.robot.description import (
    SECOND_DESCRIPTION, RobotFileError, build_description_model, describe_differences,
)
from agile_cli.robot.layout import JOINT_NAMES, LEGS

GAINS = a1.DriveGains(40.0, 1.0)


def _leg_block(xml: str, leg: str) -> str:
    """The `<body name="<leg>_hip" ...>...</body>` subtree of the generated MJCF text."""
    start = xml.index(f'<body name="{leg}_hip"')
    depth = 0
    for match in re.finditer(r"<body\b|</body>", xml[start:]):
        depth += 1 if match.group() == "<body" else -1
        if depth == 0:
            return xml[start:start + match.end()]
    raise AssertionError("unbalanced")


def _training_model_as_file(tmp_path, *, shuffle_legs: bool = False, urdf_names: bool = False):
    xml = a1.build_a1_xml(gains=GAINS)
    if shuffle_legs:  # rear legs first, left before right
        blocks = {leg: _leg_block(xml, leg) for leg in LEGS}
        start, stop = xml.index(blocks["FR"]), xml.index(blocks["RL"]) + len(blocks["RL"])
        xml = xml[:start] + "\n".join(blocks[leg] for leg in ("RL", "RR", "FL", "FR")) + xml[stop:]
        assert xml.index('name="RL_hip"') < xml.index('name="FR_hip"')
    if urdf_names:
        for name in JOINT_NAMES:
            xml = xml.replace(f'<joint name="{name}"', f'<joint name="{name}_joint"')
            xml = xml.replace(f'joint="{name}"', f'joint="{name}_joint"')
    path = tmp_path / ("shuffled.xml" if shuffle_legs else "training.xml")
    path.write_text(xml)
    return path


def _drive(cfg: EnvConfig, steps: int = 60):
    sim = A1Batch(cfg, seed=3, external_forces=True, leg_distances=True)
    actions = np.random.default_rng(0).normal(0.0, 0.6, size=(steps, cfg.num_envs, 12))
    states, sensors = [], []
    for a in actions:
        sim.step(a)
        states.append(sim.state.copy())
        sensors.append(sim.sensors().copy())
    sim.close()
    return np.array(states), np.array(sensors)


@pytest.mark.parametrize("shuffle", [False, True], ids=["as-written", "legs-reordered-urdf-names"])
def test_the_training_model_as_a_file_drives_exactly_as_the_training_model(tmp_path, shuffle):
    path = _training_model_as_file(tmp_path, shuffle_legs=shuffle, urdf_names=shuffle)
    nominal = EnvConfig(num_envs=4, threads=1).nominal(4, duration_s=2.0)
    reference_states, reference_sensors = _drive(nominal)
    states, sensors = _drive(with_robot(nominal, path))
    assert np.ptp(reference_states[:, :, 3], axis=0).min() > 0.03  # it lands and the random actions shake it
    # equal up to the decimal printing of MjSpec.to_xml (the loader rewrites the file as text;
    # inertias come back ~1e-8 off): 1e-6 after 60 steps, against 3 cm of motion
    np.testing.assert_allclose(states, reference_states, rtol=0, atol=1e-5)
    np.testing.assert_allclose(sensors, reference_sensors, rtol=0, atol=1e-4)


@pytest.fixture(scope="module")
def second():
    return build_description_model(SECOND_DESCRIPTION, gains=GAINS)


def test_the_second_description_keeps_its_own_physics(second):
    names = [mujoco.mj_id2name(second, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(1, second.njnt)]
    assert names == list(JOINT_NAMES)  # FL-first file, FR_hip_joint names: matched and put in the project's order
    assert second.opt.timestep == 0.002 and second.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert second.opt.impratio == 100
    np.testing.assert_allclose(second.dof_damping[6:], [1, 2, 2] * 4)  # abduction 1, others 2 (a1_facts.md)
    np.testing.assert_allclose(second.dof_frictionloss[6:], 0.2)
    np.testing.assert_allclose(second.dof_armature[6:], 0.01)
    # the foot spheres moved into their own bodies without changing the mass: the file's inertials
    assert second.body_mass.sum() == pytest.approx(4.713 + 4 * (0.696 + 1.013 + 0.226))
    foot = mujoco.mj_name2id(second, mujoco.mjtObj.mjOBJ_GEOM, "FR_foot")
    assert second.geom_condim[foot] == 6 and second.geom_friction[foot, 0] == pytest.approx(0.8)
    # the drive is the controller's, not the file's kp 100 position servos
    np.testing.assert_allclose(second.actuator_gainprm[:, 0], GAINS.kp)
    np.testing.assert_allclose(second.actuator_biasprm[:, :3], [[0.0, -GAINS.kp, -GAINS.kd]] * 12)
    np.testing.assert_allclose(second.actuator_forcerange, [[-a1.TORQUE_LIMIT, a1.TORQUE_LIMIT]] * 12)
    assert second.nsensordata == a1.build_model(gains=GAINS).nsensordata
    assert second.nkey == 0


def test_the_differences_table_names_what_the_second_description_changes(second):
    rows = {r["quantity"]: r for r in describe_differences(second, a1.build_model(gains=GAINS))}
    for quantity in ("timestep (s)", "friction cone", "thigh joint damping (N m s/rad)", "calf joint friction loss (N m)",
                     "thigh collision geoms", "foot contact condim"):
        assert rows[quantity]["differs"] == "yes", rows[quantity]
    assert rows["trunk mass (kg)"]["differs"] == "" and rows["total mass (kg)"]["differs"] == ""
    assert rows["thigh collision geoms"]["this description"] == "1 box"


def test_robots_stand_on_the_second_description_and_collapse_without_a_drive():
    cfg = with_robot(EnvConfig(num_envs=8, threads=1).nominal(8, duration_s=3.0), SECOND_DESCRIPTION)
    assert cfg.control.substeps == 10 and cfg.control_dt == pytest.approx(0.02)
    sim = A1Batch(cfg, seed=0)
    fallen = np.zeros(8, dtype=bool)
    for _ in range(100):  # 2 s of zero actions: the drive holds the standing pose
        r = sim.step(np.zeros((8, 12)))
        fallen |= r.terminated
        foot = sim.sensors()[:, -1, a1.SENSOR_SLICES["foot_contact"]]
        knee = sim.sensors()[:, -1, a1.SENSOR_SLICES["calf_contact"]]
    assert not fallen.any() and (foot > 0).all() and (knee == 0).all()  # feet, not shanks, carry it
    assert 0.2 < sim.state[:, 3].min()
    sim.close()
    weak = cfg.model_copy(update={"control": cfg.control.model_copy(update={"kp": 1.0, "kd": 0.05})})  # negative control
    sim = A1Batch(weak, seed=0)
    for _ in range(100):
        sim.step(np.zeros((8, 12)))
    assert (sim.state[:, 3] < 0.15).all()  # the trunk sinks to the ground
    sim.close()


def test_the_file_timestep_must_divide_the_control_step(tmp_path):
    path = tmp_path / "odd.xml"
    path.write_text(SECOND_DESCRIPTION.read_text().replace('timestep="0.002"', 'timestep="0.003"'))
    with pytest.raises(SuiteError, match="0.003 s does not divide the controller's control step 0.02"):
        with_robot(EnvConfig(), path)
    assert variant_label(with_robot(EnvConfig(), SECOND_DESCRIPTION)) == "robot-a1_independent-ideal-0ms"


def _edited(tmp_path, old: str, new: str, count: int = 1):
    text = SECOND_DESCRIPTION.read_text()
    assert text.count(old) >= count
    path = tmp_path / "edited.xml"
    path.write_text(text.replace(old, new))
    return path


@pytest.mark.parametrize("old, new, message", [
    ('name="RR_calf_joint"', 'name="RR_knee"', r"no joint for RR_calf \(or RR_calf_joint\); its joints: .*RR_knee"),
    ("<freejoint/>", "", "no free-floating trunk"),
    ('<joint axis="1 0 0" damping="1"', '<joint axis="0 0 1" damping="1"',
     r"joint FR_hip_joint turns about \[0.0, 0.0, 1.0\].*same joint conventions"),
    ('<geom name="FL" class="foot" pos="0 0 -0.2"/>', "", "no collision sphere \\(foot\\) under FL_calf"),
    ("</mujoco>", "", "not a valid MJCF file"),
], ids=["missing-joint", "no-free-joint", "wrong-axis", "no-foot", "malformed"])
def test_a_file_that_cannot_stand_in_for_the_a1_is_refused_naming_what_is_missing(tmp_path, old, new, message):
    with pytest.raises(RobotFileError, match=message) as refused:
        build_description_model(_edited(tmp_path, old, new))
    assert "edited.xml" in str(refused.value) and "\n" not in str(refused.value)


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(RobotFileError, match="nowhere.xml: robot description not found"):
        with_robot(EnvConfig(), tmp_path / "nowhere.xml")


def test_a_description_with_mesh_files_in_its_own_folder_loads_from_anywhere(tmp_path):
    """Meshes are found relative to the file (its meshdir), not to the working directory."""
    folder = tmp_path / "robot"
    (folder / "assets").mkdir(parents=True)
    (folder / "assets" / "shell.obj").write_text(
        "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    text = SECOND_DESCRIPTION.read_text().replace(
        '<compiler angle="radian" autolimits="true"/>',
        '<compiler angle="radian" autolimits="true" meshdir="assets"/>\n  <asset><mesh name="shell" file="shell.obj"/></asset>')
    text = text.replace('<freejoint/>', '<freejoint/>\n      <geom type="mesh" mesh="shell" contype="0" conaffinity="0" group="2"/>')
    (folder / "a1_meshes.xml").write_text(text)
    model = build_description_model(folder / "a1_meshes.xml", gains=GAINS)
    assert model.nmesh == 1 and model.nq == 19


# ------------------------------------------------------------------ the ground's friction survives --robot (issue 31)
def _foot_contacts(model: mujoco.MjModel) -> list:
    """MuJoCo's own contacts of the feet with the ground, with the robot lowered until its
    lowest foot is 1 mm deep (zero pose, trunk level)."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    feet = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot") for leg in LEGS]
    lowest = min(data.geom_xpos[g, 2] - model.geom_size[g, 0] for g in feet)
    data.qpos[2] -= lowest + 0.001
    mujoco.mj_forward(model, data)
    return [c for c in data.contact[:data.ncon] if {int(c.geom1), int(c.geom2)} & set(feet)]


@pytest.mark.parametrize("terrain, friction", [("slippery", 0.2), ("tiles", None)])
@pytest.mark.parametrize("foot_priority", [None, 2], ids=["as-written", "foot-priority-2"])
def test_the_ground_decides_the_friction_on_another_description_as_in_training(tmp_path, terrain, friction,
                                                                                foot_priority):
    """A foot of friction 0.8 (the second description) must not make the slippery floor
    (0.2) or the tiles (0.15-0.35) grippy, even when the file gives its feet a priority;
    the file's condim 6 stays. Read off MuJoCo's contacts, not our mixing rule."""
    from agile_cli.env.terrain import make_ground
    path = SECOND_DESCRIPTION if foot_priority is None else _edited(
        tmp_path, 'condim="6" friction="0.8 0.02 0.01"', f'condim="6" priority="{foot_priority}" friction="0.8 0.02 0.01"')
    ground = make_ground(terrain, 101)
    model = build_description_model(path, ground, gains=GAINS)
    contacts = _foot_contacts(model)
    assert len(contacts) == 4
    ground_geoms = [c.geom1 if model.geom_bodyid[c.geom1] == 0 else c.geom2 for c in contacts]
    expected = model.geom_friction[ground_geoms, 0] if friction is None else np.full(4, friction)
    if friction is None:
        assert (expected < 0.4).all()  # the tiles' own frictions, 0.15-0.35
    np.testing.assert_allclose([c.friction[0] for c in contacts], expected)
    assert all(c.dim == 6 for c in contacts)
    training = _foot_contacts(a1.build_model(ground, gains=GAINS))  # condim 3, the ground's friction
    assert all(c.dim == 3 for c in training)
    if friction is not None:
        np.testing.assert_allclose([c.friction[0] for c in training], friction)


def test_contact_friction_follows_mujocos_rule_and_fills_the_differences_table(tmp_path):
    from agile_cli.env.terrain import make_ground
    from agile_cli.robot.description import contact_friction, describe_ground_friction
    ground = make_ground("slippery", 0)
    model = build_description_model(SECOND_DESCRIPTION, ground, gains=GAINS)
    assert contact_friction(model) == (pytest.approx(0.2), pytest.approx(0.2))
    # the rule on equal priorities (the larger friction wins), checked against MuJoCo itself
    model.geom_priority[:] = 0
    assert contact_friction(model) == (pytest.approx(0.8), pytest.approx(0.8))
    assert all(c.friction[0] == pytest.approx(0.8) for c in _foot_contacts(model))
    tiles = make_ground("tiles", 101)
    rows = describe_ground_friction({"tiles": (build_description_model(SECOND_DESCRIPTION, tiles, gains=GAINS),
                                               a1.build_model(tiles, gains=GAINS))})
    assert rows[0]["this description"] == rows[0]["training model"] and rows[0]["differs"] == ""
    lo, hi = map(float, rows[0]["this description"].split("-"))
    assert 0.15 <= lo < hi <= 0.35

"""The loose-neighbourhood drive mapping (paper S3) is what the actuators apply."""

import mujoco
import numpy as np
import pytest

from agile_cli.robot import a1
from agile_cli.robot.layout import JOINT_NAMES


@pytest.fixture(scope="module")
def model():
    return a1.build_model(gains=a1.DriveGains(kp=40.0, kd=1.0))


def test_torque_is_kp_error_minus_kd_velocity(model):
    d = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    d.qpos[:] = a1.standing_qpos(model)
    theta = a1.standing_joint_positions() + rng.uniform(-0.05, 0.05, 12)
    d.qpos[7:19] = theta
    d.qvel[6:18] = rng.uniform(-2, 2, 12)
    action = rng.uniform(-0.1, 0.1, 12)
    d.ctrl[:] = a1.standing_joint_positions() + action
    mujoco.mj_forward(model, d)
    expected = 40.0 * (action + a1.standing_joint_positions() - theta) - 1.0 * d.qvel[6:18]
    np.testing.assert_allclose(d.actuator_force, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(d.sensordata[a1.SENSOR_SLICES["torque"]], expected, rtol=1e-12)


def test_torque_is_clipped_to_the_motor_limit(model):
    d = mujoco.MjData(model)
    d.qpos[:] = a1.standing_qpos(model)
    d.ctrl[:] = a1.standing_joint_positions() + np.array([2.0, -2.0, 0.5] * 4)  # 40 * 2 = 80 N*m > 33.5
    mujoco.mj_forward(model, d)
    np.testing.assert_allclose(d.actuator_force[[0, 1]], [a1.TORQUE_LIMIT, -a1.TORQUE_LIMIT])
    assert d.actuator_force[2] == pytest.approx(20.0)


def test_model_matches_the_parameter_table(model):
    assert model.opt.timestep == 0.005
    assert model.nu == 12 and model.nq == 19
    assert model.body_subtreemass[1] == pytest.approx(4.713 + 4 * (0.696 + 1.013 + 0.226))
    for i, name in enumerate(JOINT_NAMES):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        lo, hi = a1.JOINT_RANGE[name.split("_")[1]]
        np.testing.assert_allclose(model.jnt_range[jid], [lo, hi])
        assert model.actuator_trnid[i, 0] == jid  # actuator order == JOINT_NAMES order

"""The A1 motor's torque-speed envelope and the control latency (issue 21)."""

import mujoco
import numpy as np
import pytest

from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.robot import a1


def _joint_torque(motor: str, speed: float, error: float) -> float:
    """Net drive torque on the first thigh joint (actuator force plus the back-EMF part of
    the joint damping) at joint speed `speed` with target error `error`."""
    gains = a1.DriveGains(kp=40.0, kd=1.0, motor=motor)
    model = a1.build_model(gains=gains)
    data = mujoco.MjData(model)
    data.qpos[:] = a1.standing_qpos(model)
    joint = 1  # FR thigh
    data.qvel[6 + joint] = speed
    data.ctrl[:] = data.qpos[7:19]
    data.ctrl[joint] += error
    mujoco.mj_forward(model, data)
    return float(data.actuator_force[joint] - gains.back_emf * speed)


def test_the_ideal_motor_has_its_full_torque_at_any_speed():
    for speed in (0.0, 10.0, 21.0, 30.0):
        assert _joint_torque("ideal", speed, error=10.0) == pytest.approx(a1.TORQUE_LIMIT)


def test_the_a1_motor_loses_torque_linearly_to_zero_at_its_top_speed():
    for speed in (0.0, 5.0, 10.5, 21.0):
        expected = a1.TORQUE_LIMIT * (1.0 - speed / a1.JOINT_SPEED_LIMIT)
        assert _joint_torque("a1", speed, error=10.0) == pytest.approx(expected, abs=1e-9)
    assert _joint_torque("a1", 21.0, error=10.0) == pytest.approx(0.0, abs=1e-9)


def test_inside_the_envelope_the_a1_motor_is_the_ideal_drive():
    for speed, error in ((3.0, 0.1), (-8.0, -0.2), (12.0, 0.05)):
        assert _joint_torque("a1", speed, error) == pytest.approx(_joint_torque("ideal", speed, error), abs=1e-9)


def test_the_a1_motor_keeps_its_back_emf_under_randomized_damping_and_strength():
    cfg = EnvConfig(num_envs=3, threads=1)
    cfg.control.motor = "a1"
    sim = A1Batch(cfg, seed=0)
    b = a1.BACK_EMF_DAMPING
    for m in sim.models:
        assert (m.dof_damping[6:] >= b + cfg.randomization.joint_damping.range[0] - 1e-12).all()
        kd_scaled = m.actuator_biasprm[:, 2] - b  # -kd * strength
        strength = m.actuator_gainprm[:, 0] / cfg.control.kp
        np.testing.assert_allclose(kd_scaled, -cfg.control.kd * strength)
    sim.close()


def test_latency_holds_the_previous_targets_for_its_physics_steps():
    cfg = EnvConfig(num_envs=2, threads=1).nominal(2, duration_s=1.0)
    cfg.control.latency_s = 0.010  # two 5 ms physics steps of the four
    sim = A1Batch(cfg, seed=0)
    first, second = np.full((2, 12), 0.2), np.full((2, 12), -0.3)
    sim.step(first)
    before = sim.joint_targets.copy()
    sim.step(second)
    nu = sim.model.nu
    np.testing.assert_allclose(sim._ctrl[:, :2, :nu], np.broadcast_to(before[:, None], (2, 2, nu)))
    np.testing.assert_allclose(sim._ctrl[:, 2:, :nu], np.broadcast_to(sim.joint_targets[:, None], (2, 2, nu)))
    assert not np.allclose(before, sim.joint_targets)
    sim.close()


def test_latency_longer_than_a_control_step_is_refused():
    with pytest.raises(ValueError, match="longer than one control step"):
        EnvConfig(control={"latency_s": 0.05})

"""The A1 motor's torque-speed envelope and the control latency (issue 21)."""

import mujoco
import numpy as np
import pytest

from agile_cli.env.batched import A1Batch
from agile_cli.env.randomization import latency_substeps
from agile_cli.env.config import EnvConfig
from agile_cli.robot import a1


def _motor(motor: str, speed: float, error: float) -> tuple[float, float]:
    """(net motor torque on the first thigh joint, what its torque sensor reads) at joint speed
    `speed` with target error `error`. The net torque is read off the forces MuJoCo applies,
    whatever represents the motor: every actuator force on the joint plus the passive force,
    less the joint's own damping (so a back-EMF written as joint damping counts as motor too)."""
    gains = a1.DriveGains(kp=40.0, kd=1.0, motor=motor)
    model = a1.build_model(gains=gains)
    data = mujoco.MjData(model)
    data.qpos[:] = a1.standing_qpos(model)
    joint = 1  # FR thigh
    data.qvel[6 + joint] = speed
    data.ctrl[:12] = data.qpos[7:19]
    data.ctrl[joint] += error
    mujoco.mj_forward(model, data)
    dof = 6 + joint
    net = data.qfrc_actuator[dof] + data.qfrc_passive[dof] + a1.JOINT_DAMPING * speed
    return float(net), float(data.sensordata[a1.SENSOR_SLICES["torque"]][joint])


def test_the_ideal_motor_has_its_full_torque_at_any_speed():
    for speed in (0.0, 10.0, 21.0, 30.0):
        for sign in (1.0, -1.0):
            net, sensed = _motor("ideal", speed, error=10.0 * sign)
            assert net == pytest.approx(sign * a1.TORQUE_LIMIT) and sensed == pytest.approx(net)


def test_the_a1_motor_loses_torque_along_the_motion_linearly_to_zero_at_its_top_speed():
    for speed in (0.0, 5.0, 10.5, 21.0):
        expected = a1.TORQUE_LIMIT * (1.0 - speed / a1.JOINT_SPEED_LIMIT)
        for v, sign in ((speed, 1.0), (-speed, -1.0)):  # both directions of motion
            net, sensed = _motor("a1", v, error=10.0 * sign)
            assert net == pytest.approx(sign * expected, abs=1e-9)
            assert sensed == pytest.approx(net, abs=1e-9)  # the sensor reads the net motor torque
    assert _motor("a1", 21.0, error=10.0)[0] == pytest.approx(0.0, abs=1e-9)


def test_the_a1_motor_brakes_with_at_most_its_peak_torque():
    """Against the motion the driver's current limit caps the torque at the peak: braking at
    15 rad/s used to reach -33.5 - 1.595 * 15 = -57.4 N m (issue 31)."""
    for speed in (5.0, 15.0, 21.0, 30.0):
        for v, sign in ((speed, -1.0), (-speed, 1.0)):
            net, sensed = _motor("a1", v, error=10.0 * sign)
            assert net == pytest.approx(sign * a1.TORQUE_LIMIT, abs=1e-9), (v, net)
            assert sensed == pytest.approx(net, abs=1e-9)
    low, high = a1.torque_bounds(np.array([15.0, -15.0]), "a1")
    np.testing.assert_allclose(low, [-a1.TORQUE_LIMIT, -a1.TORQUE_LIMIT + a1.BACK_EMF_DAMPING * 15])
    np.testing.assert_allclose(high, [a1.TORQUE_LIMIT - a1.BACK_EMF_DAMPING * 15, a1.TORQUE_LIMIT])


def test_inside_the_envelope_the_a1_motor_is_the_ideal_drive():
    for speed, error in ((3.0, 0.1), (-8.0, -0.2), (12.0, 0.05), (12.0, -0.3)):
        assert _motor("a1", speed, error) == pytest.approx(_motor("ideal", speed, error), abs=1e-9)


def test_the_a1_motor_keeps_its_back_emf_under_randomized_damping_and_strength():
    cfg = EnvConfig(num_envs=3, threads=1)
    cfg.control.motor = "a1"
    sim = A1Batch(cfg, seed=0)
    b = a1.BACK_EMF_DAMPING
    lo, hi = cfg.randomization.joint_damping.range
    for m in sim.models:
        # the randomized damping is the joint's losses beyond the back-EMF, which has actuators of its own
        assert (m.dof_damping[6:] >= lo).all() and (m.dof_damping[6:] <= hi).all()
        np.testing.assert_allclose(m.actuator_biasprm[12:, 2], -b)  # motor strength leaves the back-EMF alone
        kd_scaled = m.actuator_biasprm[:12, 2] - b  # -kd * strength
        strength = m.actuator_gainprm[:12, 0] / cfg.control.kp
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


# ------------------------------------------------------------------ latency in whole physics steps (issue 31)
@pytest.mark.parametrize("ms", [2.0, 12.0, 7.5])
def test_a_latency_that_is_not_a_whole_number_of_physics_steps_is_refused_not_rounded(ms):
    """2 ms used to run as 0 ms and 12 ms as 10 ms, under the name the user gave."""
    with pytest.raises(ValueError, match=rf"control.latency_s: {ms:g} ms is not a whole number of physics steps of "
                                          r"5 ms \(at this control rate: 0, 5, 10, 15, 20 ms\)"):
        EnvConfig(control={"latency_s": ms / 1000})
    with pytest.raises(ValueError, match="randomization.latency.range"):
        EnvConfig(randomization={"latency": {"enabled": True, "range": (0.0, ms / 1000)}})


def test_a_latency_of_whole_steps_acts_for_exactly_those_steps():
    for ms, steps in ((0.0, 0), (5.0, 1), (15.0, 3), (20.0, 4)):
        sim = A1Batch(EnvConfig(num_envs=2, threads=1, control={"latency_s": ms / 1000}).nominal(2), seed=0)
        assert (sim.latency_substeps == steps).all()
        sim.close()


def test_on_a_robot_with_2_ms_steps_12_ms_is_six_whole_steps():
    from agile_cli.evaluation.suite import with_variant
    from agile_cli.robot.description import SECOND_DESCRIPTION

    cfg = with_variant(EnvConfig(num_envs=2, threads=1).nominal(2), {"latency_s": 0.012}, SECOND_DESCRIPTION)
    assert cfg.control.physics_dt == 0.002 and cfg.control.latency_s == 0.012
    sim = A1Batch(cfg, seed=0)
    assert (sim.latency_substeps == 6).all()
    sim.close()


def test_randomized_latency_draws_whole_steps_uniformly_over_the_range():
    cfg = EnvConfig(num_envs=2000, threads=1, randomization={"latency": {"enabled": True, "range": (0.0, 0.02)}})
    steps = latency_substeps(cfg, seed=3)  # only the draw: no 2000 simulations
    counts = np.bincount(steps, minlength=5)
    assert steps.dtype.kind == "i" and len(counts) == 5  # 0, 5, 10, 15, 20 ms and nothing else
    np.testing.assert_allclose(counts / cfg.num_envs, 0.2, atol=0.03)  # each 1/5 (rounding gave the ends 1/8)
    with pytest.raises(ValueError, match="randomization.latency.distribution"):
        EnvConfig(randomization={"latency": {"enabled": True, "range": (0.005, 0.02), "distribution": "log_uniform"}})

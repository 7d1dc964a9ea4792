"""Domain randomization of the hardware (issue 32): the motors' torque-speed slope, armature and
leg-link masses, each drawn per environment, each checked on the physics it changes."""

import mujoco
import numpy as np
import pytest

from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.robot import a1


def _batch(*items: str, n: int = 6, **control) -> A1Batch:
    cfg = EnvConfig(num_envs=n, threads=1, control=control)
    for item in items:
        getattr(cfg.randomization, item).enabled = True
    return A1Batch(cfg, seed=0)


def _net_thigh_torque(model: mujoco.MjModel, speed: float, error: float) -> float:
    """The motor's net torque on the FR thigh at joint speed `speed` and target error `error`:
    every actuator's force on the joint (drive and back-EMF, after the joint's clamp)."""
    data = mujoco.MjData(model)
    data.qpos[:] = a1.standing_qpos(model)
    data.qvel[7] = speed
    data.ctrl[:12] = data.qpos[7:19]
    data.ctrl[1] += error
    mujoco.mj_forward(model, data)
    return float(data.qfrc_actuator[7])


def test_each_env_has_the_torque_speed_envelope_of_its_own_back_emf():
    sim = _batch("motor_back_emf")
    slopes = sim.randomization.motor_back_emf
    lo, hi = sim.cfg.randomization.motor_back_emf.range
    assert (slopes >= lo).all() and (slopes <= hi).all() and np.ptp(slopes) > 0.3
    strength = sim.randomization.strength
    for model, b, s in zip(sim.models, slopes, strength):
        # full command along the motion at 10 rad/s: the envelope, 33.5 - b * 10
        assert _net_thigh_torque(model, 10.0, 10.0) == pytest.approx(a1.TORQUE_LIMIT - b * 10.0, abs=1e-6)
        # braking against the motion: capped at the peak whatever the slope
        assert _net_thigh_torque(model, 10.0, -10.0) == pytest.approx(-a1.TORQUE_LIMIT, abs=1e-6)
        # inside the envelope: the ideal drive, kp and kd scaled by the env's motor strength
        kp, kd = sim.cfg.control.kp * s, sim.cfg.control.kd * s
        assert _net_thigh_torque(model, 2.0, 0.1) == pytest.approx(kp * 0.1 - kd * 2.0, abs=1e-6)
    sim.close()


def test_a_slope_of_zero_is_the_ideal_motor():
    sim = _batch("motor_back_emf", n=1)
    model = sim.models[0]
    model.actuator_biasprm[:12, 2] -= sim.randomization.motor_back_emf[0]  # the same model at slope 0
    model.actuator_biasprm[12:, 2] = 0.0
    assert _net_thigh_torque(model, 15.0, 10.0) == pytest.approx(a1.TORQUE_LIMIT, abs=1e-6)
    sim.close()


def test_without_the_back_emf_item_the_models_keep_control_motor():
    ideal, a1_motor = _batch(n=2), _batch(n=2, motor="a1")
    assert ideal.model.nu == 12 and a1_motor.model.nu == 24
    for model in a1_motor.models:
        np.testing.assert_allclose(model.actuator_biasprm[12:, 2], -a1.BACK_EMF_DAMPING)
    ideal.close(), a1_motor.close()


def test_armature_and_link_masses_are_drawn_per_joint_within_their_ranges():
    sim = _batch("armature", "link_mass")
    base, dr = sim.model, sim.cfg.randomization
    links = base.jnt_bodyid[1:]
    trunk = mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_BODY, "trunk")
    assert trunk not in links and len(set(links)) == 12
    for i, model in enumerate(sim.models):
        np.testing.assert_allclose(model.dof_armature[6:], sim.randomization.armature[i])
        assert (model.dof_armature[6:] >= dr.armature.range[0]).all() and (model.dof_armature[6:] <= dr.armature.range[1]).all()
        scale = model.body_mass[links] / base.body_mass[links]
        np.testing.assert_allclose(scale, sim.randomization.link_mass[i])
        np.testing.assert_allclose(model.body_inertia[links], base.body_inertia[links] * scale[:, None])
        assert (scale >= dr.link_mass.range[0]).all() and (scale <= dr.link_mass.range[1]).all()
    assert np.ptp(sim.randomization.link_mass) > 0.05  # drawn, not the nominal
    sim.close()


def test_the_drawn_link_masses_reach_the_physics():
    """Gravity's generalized force on the free joint's height is the total mass the simulation
    uses (computed at run time from the drawn masses, not the model's compiled subtree masses)."""
    sim = _batch("link_mass", n=2)
    weights = []
    for model in sim.models:
        data = mujoco.MjData(model)
        data.qpos[:] = a1.standing_qpos(model)
        mujoco.mj_forward(model, data)
        weights.append(data.qfrc_bias[2] / -model.opt.gravity[2])
    np.testing.assert_allclose(weights, [m.body_mass[1:].sum() for m in sim.models], rtol=1e-9)
    assert weights[0] != pytest.approx(weights[1])
    sim.close()


def test_the_evaluation_models_are_nominal():
    cfg = EnvConfig(num_envs=2, threads=1)
    cfg.randomization.motor_back_emf.enabled = True
    nominal = A1Batch(cfg.nominal(2), seed=0)
    assert nominal.model.nu == 12  # the ideal motor: the back-EMF is randomized in training only
    nominal.close()


@pytest.mark.parametrize("item, low", [("motor_back_emf", -1e9), ("armature", -0.01), ("joint_damping", -0.1),
                                       ("link_mass", 0.0), ("friction", -0.5)])
def test_a_range_no_hardware_has_is_refused_naming_the_item(item, low):
    from agile_cli.rl.config import ConfigError, resolve_config

    with pytest.raises(ConfigError, match=f"randomization: {item}.range: must"):
        resolve_config("smoke", overrides=[f"env.randomization.{item}.range=[{low}, 1.0]"])

"""Mirror maps are involutions, and a true symmetry of the (symmetric) physics."""

import mujoco
import mujoco.rollout
import numpy as np
import torch

from agile_cli.env import core
from agile_cli.env.observation import OBS_LAYOUT
from agile_cli.robot import a1
from agile_cli.robot.layout import JOINT_NAMES
from agile_cli.env.mirror import ACTION_MIRROR, OBS_MIRROR, mirror_qpos, mirror_qvel


def test_mirror_is_an_involution_and_a_signed_permutation():
    for m in (OBS_MIRROR, ACTION_MIRROR):
        mat = m.matrix()
        np.testing.assert_array_equal(mat @ mat, np.eye(len(m.perm)))
        assert sorted(m.perm.tolist()) == list(range(len(m.perm)))
        assert set(np.abs(m.sign)) == {1.0}


def test_mirror_swaps_legs_and_flips_the_right_signs():
    obs = np.arange(48, dtype=float) + 1.0
    out = OBS_MIRROR(obs)
    lin, ang, cmd = OBS_LAYOUT.slice("base_lin_vel"), OBS_LAYOUT.slice("base_ang_vel"), OBS_LAYOUT.slice("command")
    np.testing.assert_array_equal(out[lin], [1, -2, 3])
    np.testing.assert_array_equal(out[ang], [-4, 5, -6])
    np.testing.assert_array_equal(out[cmd], [7, -8, -9])
    jp = OBS_LAYOUT.slice("joint_pos")
    # FR (0..2) receives FL (3..5), hip negated
    np.testing.assert_array_equal(out[jp][:3], [-obs[jp][3], obs[jp][4], obs[jp][5]])
    assert JOINT_NAMES[:6] == ("FR_hip", "FR_thigh", "FR_calf", "FL_hip", "FL_thigh", "FL_calf")


def test_mirror_works_on_torch_tensors():
    x = torch.randn(5, 48)
    assert torch.allclose(OBS_MIRROR(x), torch.as_tensor(OBS_MIRROR(x.numpy())).float())
    assert OBS_MIRROR(x).dtype == torch.float32


def test_observation_of_mirrored_state_is_mirrored_observation():
    rng = np.random.default_rng(1)
    qpos = np.tile(a1.standing_qpos(a1.build_model()), (8, 1))
    qpos[:, 3:7] = rng.normal(size=(8, 4))
    qpos[:, 3:7] /= np.linalg.norm(qpos[:, 3:7], axis=1, keepdims=True)
    qpos[:, 7:] += rng.normal(0, 0.2, (8, 12))
    qvel = rng.normal(size=(8, 18))
    cmd, last = rng.normal(size=(8, 3)), rng.normal(size=(8, 12))
    theta0 = a1.standing_joint_positions()

    def obs(q, v, c, a):
        return core.observation(core.body_frame_quantities(q, v), c, q[:, 7:], v[:, 6:], theta0, a)

    cmd_m = cmd * np.array([1, -1, -1])
    np.testing.assert_allclose(obs(mirror_qpos(qpos), mirror_qvel(qvel), cmd_m, ACTION_MIRROR(last)),
                               OBS_MIRROR(obs(qpos, qvel, cmd, last)), atol=1e-12)


def _rollout_residual(symmetric: bool, n: int = 32, nstep: int = 8) -> tuple[float, float]:
    """Max |M(step(s, u)) - step(M s, M u)| over random states on the ground and in the air."""
    model = a1.build_model(symmetric=symmetric, gains=a1.DriveGains(40.0, 1.0))
    rng = np.random.default_rng(0)
    q = np.tile(a1.standing_qpos(model), (n, 1))
    q[:, 7:] += rng.uniform(-0.3, 0.3, (n, 12))
    q[:, 2] = rng.uniform(0.2, 0.32, n)
    yaw = rng.uniform(-np.pi, np.pi, n)
    q[:, 3], q[:, 6] = np.cos(yaw / 2), np.sin(yaw / 2)
    v = rng.normal(0, 0.5, (n, 18))
    s = np.zeros((n, core.STATE_SIZE))
    s[:, core.STATE_QPOS], s[:, core.STATE_QVEL] = q, v
    s_m = s.copy()
    s_m[:, core.STATE_QPOS], s_m[:, core.STATE_QVEL] = mirror_qpos(q), mirror_qvel(v)
    ctrl = a1.standing_joint_positions() + rng.normal(0, 0.3, (n, nstep, 12))  # theta0 is mirror-invariant
    pool = mujoco.rollout.Rollout(nthread=1)
    data = [mujoco.MjData(model)]
    warm = np.zeros((n, model.nv))
    out, _ = pool.rollout([model] * n, data, s, ctrl, nstep=nstep, initial_warmstart=warm)
    out_m, _ = pool.rollout([model] * n, data, s_m, ACTION_MIRROR(ctrl), nstep=nstep, initial_warmstart=warm)
    pool.close()
    a, b = out[:, -1], out_m[:, -1]
    return (float(np.abs(mirror_qpos(a[:, core.STATE_QPOS]) - b[:, core.STATE_QPOS]).max()),
            float(np.abs(mirror_qvel(a[:, core.STATE_QVEL]) - b[:, core.STATE_QVEL]).max()))


def test_physics_is_mirror_equivariant_on_the_symmetric_model():
    dq, dv = _rollout_residual(symmetric=True)
    assert dq < 1e-9 and dv < 1e-7, (dq, dv)


def test_real_a1_is_measurably_asymmetric():
    # the trunk COM is 4.1 mm left: the same check leaves a clear residual (reported in the docs)
    dq, dv = _rollout_residual(symmetric=False)
    sym_dq, _ = _rollout_residual(symmetric=True)
    assert dq > 1e3 * max(sym_dq, 1e-15)

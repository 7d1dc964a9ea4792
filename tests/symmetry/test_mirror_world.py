"""The mirror-world network, the roll convention and the composite controller's selector."""

import numpy as np
import pytest
import torch

from agile_cli.env import core
from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.env.observation import ACTION_SIZE, OBS_LAYOUT, OBS_SIZE
from agile_cli.rl.actor_critic import ActorMean
from agile_cli.robot import a1
from agile_cli.symmetry.impact_test import set_lateral_velocity
from agile_cli.env.mirror import ACTION_MIRROR, OBS_MIRROR
from agile_cli.control.composite import (
    CompositeController,
    MirrorWorldPolicy,
    deterministic_policy,
    roll_from_gravity,
    select,
)

GRAVITY = OBS_LAYOUT.slice("gravity")
BAND = 0.05


@pytest.fixture(scope="module")
def policy() -> torch.nn.Module:
    """A random, deliberately asymmetric policy with a non-trivial normalizer."""
    torch.manual_seed(0)
    actor = ActorMean(OBS_SIZE, ACTION_SIZE, (32, 16), 0.5)
    actor.normalizer.mean.copy_(torch.randn(OBS_SIZE) * 0.3)
    actor.normalizer.var.copy_(torch.rand(OBS_SIZE) + 0.5)
    return deterministic_policy(actor).eval()


def obs_with_roll(rolls) -> torch.Tensor:
    """Random observations whose gravity block is that of a trunk rolled by `rolls` (rad)."""
    rolls = torch.as_tensor(rolls, dtype=torch.float32).reshape(-1)
    obs = torch.randn(len(rolls), OBS_SIZE, generator=torch.Generator().manual_seed(len(rolls)))
    obs[:, GRAVITY] = torch.stack([torch.zeros_like(rolls), -torch.sin(rolls), -torch.cos(rolls)], dim=1)
    return obs


def test_mirror_layers_are_involutions(policy):
    net = MirrorWorldPolicy(policy)
    for layer, size in ((net.state_mirror, OBS_SIZE), (net.action_mirror, ACTION_SIZE)):
        w = layer.weight
        assert layer.bias is None and not w.requires_grad
        torch.testing.assert_close(w @ w, torch.eye(size), rtol=0, atol=0)


def test_mirror_world_policy_is_mirrored_action_of_mirrored_state(policy):
    obs = torch.randn(64, OBS_SIZE)
    with torch.no_grad():
        expected = ACTION_MIRROR(policy(OBS_MIRROR(obs)))
        torch.testing.assert_close(MirrorWorldPolicy(policy)(obs), expected)
        # the asymmetric test policy really differs from its mirror image
        assert (MirrorWorldPolicy(policy)(obs) - policy(obs)).abs().max() > 1e-2


def test_roll_convention_left_side_down_is_negative():
    """Tilt the trunk about its forward axis so the left side (+y) goes down."""
    angle = 0.3
    qpos = np.tile(a1.standing_qpos(a1.build_model()), (1, 1))
    qpos[:, 3:7] = [np.cos(-angle / 2), np.sin(-angle / 2), 0.0, 0.0]  # rotation of -0.3 rad about x
    left_point_world = core.quat_to_rotmat(qpos[:, 3:7])[0] @ np.array([0.0, 1.0, 0.0])
    assert left_point_world[2] < 0  # the left side is down
    gravity = core.body_frame_quantities(qpos, np.zeros((1, 18)))["gravity"]
    roll = roll_from_gravity(torch.as_tensor(gravity))
    assert roll.item() == pytest.approx(-angle)


def test_a_push_to_the_left_rolls_the_trunk_left_side_down():
    """The physics behind the advantage mapping: moving left means roll < 0."""
    sim = A1Batch(EnvConfig(threads=1).nominal(2, duration_s=2.0), seed=0)
    try:
        sim.set_command(np.zeros(3))
        for _ in range(25):  # stand (zero action holds theta0)
            sim.step(np.zeros((2, 12)))
        set_lateral_velocity(sim, np.array([1.0, -1.0]), np.ones(2, dtype=bool))
        for _ in range(5):
            obs = sim.step(np.zeros((2, 12))).obs
        roll = roll_from_gravity(torch.as_tensor(obs[:, GRAVITY]))
        assert roll[0] < -0.05 and roll[1] > 0.05  # pushed left: left side down; pushed right: right side down
    finally:
        sim.close()


def test_select_switches_only_outside_the_band():
    roll = torch.tensor([-0.2, -0.04, 0.0, 0.04, 0.2])
    for state in (False, True):
        active = torch.full((5,), state)
        left = select(roll, active, BAND, 1.0)  # left advantage: original while leaning left (roll < 0)
        assert left.tolist() == [False, state, state, state, True]
        right = select(roll, active, BAND, -1.0)
        assert right.tolist() == [True, state, state, state, False]


@pytest.mark.parametrize("advantage, sign", [("left", -1.0), ("right", 1.0)])
def test_composite_is_the_plain_policy_on_the_advantage_side(policy, advantage, sign):
    """sign: the roll sign of the advantage side (left side down is roll < 0)."""
    controller = CompositeController(policy, advantage, BAND, num_envs=16)
    with torch.no_grad():
        strong = obs_with_roll(sign * torch.linspace(0.06, 0.6, 16))
        torch.testing.assert_close(controller(strong), policy(strong), rtol=0, atol=0)
        weak = obs_with_roll(-sign * torch.linspace(0.06, 0.6, 16))
        torch.testing.assert_close(controller(weak), MirrorWorldPolicy(policy)(weak), rtol=0, atol=0)
        assert controller.mirror_active.all()


def test_hysteresis_prevents_chattering_inside_the_band(policy):
    controller = CompositeController(policy, "left", BAND, num_envs=1)
    sweep = 0.8 * BAND * np.sin(np.linspace(0, 6 * np.pi, 120))  # crosses 0 again and again
    states = []
    with torch.no_grad():
        for r in sweep:  # starts on the original network and stays there
            controller(obs_with_roll([r]))
            states.append(bool(controller.mirror_active))
        assert not any(states)
        controller(obs_with_roll([1.5 * BAND]))  # leaning right, beyond the band: mirror world
        assert bool(controller.mirror_active)
        states = []
        for r in sweep:  # back inside the band: stays on the mirror network
            controller(obs_with_roll([r]))
            states.append(bool(controller.mirror_active))
        assert all(states)
        controller(obs_with_roll([-1.5 * BAND]))  # leaning left beyond the band: original again
        assert not bool(controller.mirror_active)


def test_selector_state_is_per_environment_and_resets(policy):
    controller = CompositeController(policy, "right", BAND, num_envs=3)
    with torch.no_grad():
        controller(obs_with_roll([-0.3, 0.0, 0.3]))  # right advantage: roll < 0 is the weak side
        assert controller.mirror_active.tolist() == [True, False, False]
        controller.reset_selector(torch.tensor([True, False, False]))
        assert controller.mirror_active.tolist() == [False, False, False]
        with pytest.raises(RuntimeError, match="resize"):
            controller(obs_with_roll([0.0, 0.0]))
        controller.resize(2)
        assert controller(obs_with_roll([0.0, 0.0])).shape == (2, ACTION_SIZE)


def test_composite_controller_exports_with_torch_export(policy):
    """The stateless form (selector state in and out) exports as one graph whose
    selector logic matches the eager controller step by step."""
    from agile_cli.export.controller import DeployedComposite

    eager = CompositeController(policy, "left", BAND, num_envs=4)
    deployed = DeployedComposite(CompositeController(policy, "left", BAND, num_envs=4)).eval()
    batch = torch.export.Dim("batch", min=1, max=64)
    with torch.no_grad():
        exported = torch.export.export(deployed, (obs_with_roll([0.0] * 4), torch.zeros(4)),
                                       dynamic_shapes=({0: batch}, {0: batch})).module()
        state = torch.zeros(4)
        for rolls in ([0.0, 0.3, -0.3, 0.02], [0.02, 0.0, 0.0, 0.3], [-0.2, -0.01, 0.01, 0.0]):
            obs = obs_with_roll(rolls)
            action, state = exported(obs, state)
            torch.testing.assert_close(action, eager(obs))
            assert torch.equal(state.bool(), eager.mirror_active)


class ConstantPolicy(torch.nn.Module):
    """Does not react: the same (zero) action whatever it observes."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.zeros(obs.shape[0], ACTION_SIZE)


def test_a_policy_that_does_not_react_gains_nothing_from_the_mirror_world():
    """Negative control: the mirror world of a non-reacting policy is itself (M_a 0 = 0),
    so the composite controller falls exactly as often, on each side, as the plain policy."""
    from agile_cli.evaluation.symmetry_eval import numpy_policy, side_stats
    from agile_cli.symmetry.impact_test import ImpactTestConfig, push_test_env_config, run_push_tests

    n = 24
    policy = ConstantPolicy()
    controller = CompositeController(policy, "left", BAND, num_envs=n)
    protocol = ImpactTestConfig(pushes_per_test=2, settle_s=0.3, interval_s=0.6)
    env_cfg = push_test_env_config(EnvConfig(threads=2), protocol, n)
    push_sign = np.where(np.arange(n) % 2 == 0, -1.0, 1.0)

    def falls(act, on_reset=None) -> dict:
        sim = A1Batch(env_cfg, seed=5)
        try:
            fell = run_push_tests(sim, act, push_sign, 1.5, protocol, np.random.default_rng(1), on_reset=on_reset)
        finally:
            sim.close()
        return side_stats(fell, push_sign)

    plain = falls(numpy_policy(policy))
    composite = falls(numpy_policy(controller), on_reset=lambda mask: controller.reset_selector(torch.as_tensor(mask)))
    assert plain == composite
    assert plain["left"]["falls"] + plain["right"]["falls"] > 0  # the pushes do topple it: the test has power

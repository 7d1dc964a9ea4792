"""The KL the adaptive learning rate reads: exact for diagonal Gaussians, and not inflated."""

import math

import torch
from torch.distributions import Normal, kl_divergence

from tensordict import TensorDict

from agile_cli.env.observation import ACTION_SIZE, OBS_SIZE
from agile_cli.rl.actor_critic import build_actor_critic
from agile_cli.rl.config import resolve_config
from agile_cli.rl.ppo import PPO, gaussian_kl


def test_gaussian_kl_matches_a_hand_computed_value():
    # KL(N(0,1) || N(1,2^2)) = ln 2 + (1 + 1) / (2 * 4) - 1/2
    value = gaussian_kl(torch.tensor([[0.0]]), torch.tensor([[1.0]]), torch.tensor([[1.0]]), torch.tensor([[2.0]]))
    assert math.isclose(float(value), math.log(2) + 0.25 - 0.5, rel_tol=1e-6)
    # two action dimensions add up; a distribution has zero KL to itself
    two = gaussian_kl(torch.tensor([[0.0, 0.0]]), torch.tensor([[1.0, 1.0]]), torch.tensor([[1.0, 0.0]]),
                      torch.tensor([[2.0, 1.0]]))
    assert math.isclose(float(two), float(value), rel_tol=1e-6)
    assert float(gaussian_kl(torch.zeros(1, 12), torch.ones(1, 12), torch.zeros(1, 12), torch.ones(1, 12))) == 0.0


def test_gaussian_kl_agrees_with_torch_for_random_policies():
    g = torch.Generator().manual_seed(0)
    loc_p, loc_q = torch.randn(64, 12, generator=g), torch.randn(64, 12, generator=g)
    scale_p, scale_q = torch.rand(64, 12, generator=g) + 0.1, torch.rand(64, 12, generator=g) + 0.1
    expected = kl_divergence(Normal(loc_p, scale_p), Normal(loc_q, scale_q)).sum(-1)
    assert torch.allclose(gaussian_kl(loc_p, scale_p, loc_q, scale_q), expected, atol=1e-5)


def test_the_update_reads_the_exact_kl_of_a_shifted_policy():
    # behaviour policy = the actor now; shift every action mean by d: KL = 12 d^2 / (2 sigma^2)
    cfg = resolve_config("smoke")
    actor, critic, actor_net, _ = build_actor_critic(OBS_SIZE, ACTION_SIZE, (16,), init_std=0.5)
    ppo = PPO(cfg, actor, critic, actor_net)
    obs = torch.randn(32, OBS_SIZE, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        loc, scale = actor_net(obs)
    mb = TensorDict({"observation": obs, "loc": loc, "scale": scale}, batch_size=[32])
    assert float(ppo._kl(mb, None)) == 0.0
    with torch.no_grad():
        actor_net.net[-1].bias += 0.1
    assert math.isclose(float(ppo._kl(mb, None)), ACTION_SIZE * 0.1**2 / (2 * 0.5**2), rel_tol=1e-4)


def test_the_kl_read_from_the_loss_forward_equals_a_separate_forward():
    """The update takes the current Gaussian from the loss's own actor call (a forward hook);
    it must be exactly what a second forward pass would give, in bf16 and in fp32."""
    for bf16 in (True, False):
        cfg = resolve_config("smoke")
        actor, critic, actor_net, _ = build_actor_critic(OBS_SIZE, ACTION_SIZE, (16,), init_std=0.5, bf16=bf16)
        ppo = PPO(cfg, actor, critic, actor_net)
        g = torch.Generator().manual_seed(1)
        obs = torch.randn(32, OBS_SIZE, generator=g)
        mb = TensorDict({"observation": obs}, batch_size=[32])
        with torch.no_grad():
            actor(mb)  # behaviour: loc, scale, action, action_log_prob
        mb.set("advantage", torch.randn(32, 1, generator=g))
        mb.set("value_target", torch.randn(32, 1, generator=g))
        with torch.no_grad():
            actor_net.net[-1].bias += 0.05  # the policy has moved since collection
        out, current = ppo._loss_with_policy_output(mb)
        assert current is not None and current[0].shape == (32, ACTION_SIZE)
        from_loss = ppo._kl(mb, out, current)
        separate = ppo._kl(mb, out)
        assert float(from_loss) > 0 and torch.equal(from_loss, separate)


def test_loading_a_ppo_state_keeps_this_configs_kl_rule():
    """An earlier stage's (or an edited config's) optimizer state brings Adam and the rate, not
    the KL rule's settings."""
    saved_cfg = resolve_config("smoke", overrides=["ppo.desired_kl=0.008", "ppo.min_learning_rate=1e-6"])
    actor, critic, actor_net, _ = build_actor_critic(OBS_SIZE, ACTION_SIZE, (16,), init_std=0.5)
    saved = PPO(saved_cfg, actor, critic, actor_net)
    saved.optimizer.param_groups[0]["lr"] = 2e-5
    cfg = resolve_config("smoke", overrides=["ppo.desired_kl=0.02", "ppo.min_learning_rate=3e-5", "ppo.kl_factor=2.0"])
    ppo = PPO(cfg, actor, critic, actor_net)
    ppo.load_state_dict(saved.state_dict())
    assert ppo.optimizer.param_groups[0]["lr"] == 2e-5  # the rate carries over
    assert (ppo.scheduler.target_kl, ppo.scheduler.min_lr, ppo.scheduler.factor) == (0.02, 3e-5, 2.0)

"""Train-time symmetry pieces of PPO: mirrored minibatches and the mirror loss."""

import torch
from tensordict import TensorDict

from agile_cli.rl.actor_critic import ActorMean
from agile_cli.rl.config import resolve_config
from agile_cli.rl.ppo import MINIBATCH_KEYS, linear_lr_ceiling, mirror_minibatch, symmetry_loss
from agile_cli.env.mirror import A1_SYMMETRY, ACTION_MIRROR, OBS_MIRROR


def minibatch(n=16):
    g = torch.Generator().manual_seed(0)
    fields = {k: torch.randn(n, 48 if k == "observation" else 12, generator=g) for k in ("observation", "action", "loc")}
    fields["scale"] = torch.rand(n, 12, generator=g) + 0.1
    for k in ("action_log_prob", "advantage", "value_target", "state_value"):
        fields[k] = torch.randn(n, 1, generator=g)
    return TensorDict(fields, batch_size=[n])


def test_mirrored_minibatch_reflects_states_and_actions_and_keeps_returns():
    mb = minibatch()
    m = mirror_minibatch(mb, A1_SYMMETRY)
    assert set(m.keys()) == set(MINIBATCH_KEYS)
    assert torch.equal(m["observation"], OBS_MIRROR(mb["observation"]))
    assert torch.equal(m["action"], ACTION_MIRROR(mb["action"]))
    assert torch.equal(m["advantage"], mb["advantage"]) and torch.equal(m["value_target"], mb["value_target"])
    assert (m["scale"] > 0).all()
    twice = mirror_minibatch(m, A1_SYMMETRY)
    for k in MINIBATCH_KEYS:
        assert torch.equal(twice[k], mb[k]), k


def test_mirror_loss_is_zero_exactly_for_an_equivariant_policy():
    torch.manual_seed(0)
    actor = ActorMean(48, 12, (32,), 1.0)
    obs = torch.randn(64, 48)
    assert symmetry_loss(actor, obs, A1_SYMMETRY) > 1e-3  # a random network is not equivariant

    class Symmetrized(torch.nn.Module):  # (pi(s) + M_a pi(M s)) / 2 is equivariant by construction
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def act(self, s):
            return 0.5 * (self.inner.act(s) + ACTION_MIRROR(self.inner.act(OBS_MIRROR(s))))

    assert symmetry_loss(Symmetrized(actor), obs, A1_SYMMETRY) < 1e-10


def test_learning_rate_ceiling_decays_linearly_to_the_floor():
    cfg = resolve_config("smoke", overrides=["epochs=11"])
    assert linear_lr_ceiling(cfg, 0) == 3e-4
    assert abs(linear_lr_ceiling(cfg, 5) - (3e-4 + 1e-6) / 2) < 1e-12
    assert abs(linear_lr_ceiling(cfg, 10) - 1e-6) < 1e-15 and linear_lr_ceiling(cfg, 50) == 1e-6

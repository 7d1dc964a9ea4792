"""Policy and value networks of paper Table S2, with empirical observation normalization.

Actor: obs(48) -> normalize -> ELU(512) -> ELU(256) -> ELU(128) -> Linear(12) = action mean,
with a state-independent learned log standard deviation (the Gaussian exploration noise
on the action output). Critic: the same trunk shape ending in one value.
The normalizer belongs to the actor so that the exported controller carries it.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor
from torch.distributions import Independent, Normal


class EmpiricalNormalization(nn.Module):
    """Running mean / variance of observations (Chan et al. parallel update), frozen in forward.

    The trainer calls `update` once per collected batch, so normalization is a function of
    the data seen, stored in buffers (checkpointed and exported with the actor).
    """

    def __init__(self, size: int, eps: float = 1e-2, clip: float = 10.0):
        super().__init__()
        self.eps, self.clip = eps, clip
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("var", torch.ones(size))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).to(torch.float64)
        n = x.shape[0]
        batch_mean, batch_var = x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean.to(torch.float64)
        new_mean = self.mean + (delta * n / total).to(self.mean.dtype)
        m2 = self.var.to(torch.float64) * self.count + batch_var * n + delta**2 * self.count * n / total
        self.mean.copy_(new_mean)
        self.var.copy_((m2 / total).to(self.var.dtype))
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # eps is added to the std (as rsl_rl does): an almost constant input (gravity while
        # standing) is not blown up into +-clip by its tiny variance
        return ((x - self.mean) / (torch.sqrt(self.var) + self.eps)).clamp(-self.clip, self.clip)


def mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ELU())
    return nn.Sequential(*layers)


def run_mlp(net: nn.Module, x: torch.Tensor, bf16: bool) -> torch.Tensor:
    """net(x) in float32, or with bfloat16 matmuls (fp32 accumulation) when bf16."""
    if not bf16:
        return net(x)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        return net(x).float()


class ActorMean(nn.Module):
    """obs -> (loc, scale) of the Gaussian policy."""

    def __init__(self, obs_size: int, action_size: int, hidden: tuple[int, ...], init_std: float, bf16: bool = False):
        super().__init__()
        self.bf16 = bf16  # training-time precision of forward(); act() is always float32
        self.normalizer = EmpiricalNormalization(obs_size)
        self.net = mlp([obs_size, *hidden, action_size])
        self.log_std = nn.Parameter(torch.full((action_size,), float(torch.log(torch.tensor(init_std)))))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = run_mlp(self.net, self.normalizer(obs), self.bf16)
        return loc, self.log_std.exp().expand_as(loc)

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action (the mean): what a deployed controller runs."""
        return self.net(self.normalizer(obs))


class Critic(nn.Module):
    def __init__(self, obs_size: int, hidden: tuple[int, ...], normalizer: EmpiricalNormalization, bf16: bool = False):
        super().__init__()
        self.bf16 = bf16
        self.normalizer = normalizer  # shared with the actor (same observations)
        self.net = mlp([obs_size, *hidden, 1])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return run_mlp(self.net, self.normalizer(obs), self.bf16)


class IndependentNormal(Independent):
    """Diagonal Gaussian over the 12 actions (log-prob summed over the action dims)."""

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor):
        super().__init__(Normal(loc, scale), 1)

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.mean


def build_actor_critic(obs_size: int, action_size: int, hidden: tuple[int, ...], init_std: float, bf16: bool = False):
    """TorchRL modules: a ProbabilisticActor writing "action"/"action_log_prob" and a value
    module writing "state_value"; plus the raw torch modules for export and checkpoints."""
    actor_net = ActorMean(obs_size, action_size, hidden, init_std, bf16)
    critic_net = Critic(obs_size, hidden, actor_net.normalizer, bf16)
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=IndependentNormal,
        return_log_prob=True,
    )
    critic = TensorDictModule(critic_net, in_keys=["observation"], out_keys=["state_value"])
    return actor, critic, actor_net, critic_net

"""One PPO update (Schulman et al. 2017) on a collected batch, with TorchRL's pieces.

Read top to bottom: GAE advantages -> for each epoch, shuffled minibatches -> ClipPPOLoss
-> gradient step -> KL-adaptive learning rate. The learning rate follows TorchRL's
`KLAdaptiveLR` (rsl_rl's rule; threshold 0.008 in Table S3, 0.01 in the laptop preset), fed
the analytic Gaussian KL of each minibatch (`ppo.kl_estimator`), under a ceiling that decays
linearly from 3e-4 to 1e-6 over training (Table S3's dynamic learning rate).

Symmetry options (beyond the paper, see `agile train --symmetry`):
  augment  every minibatch is doubled with its mirror image (Mittal et al. 2024, rsl_rl)
  loss     an extra term ||pi(M s) - M_a pi(s)||^2 pulls the policy toward equivariance
           (Yu et al. 2018)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import ClipPPOLoss, KLAdaptiveLR
from torchrl.objectives.value import GAE

from agile_cli.env.mirror import SymmetryMaps
from agile_cli.rl.config import TrainConfig


def linear_lr_ceiling(cfg: TrainConfig, epoch: int) -> float:
    """Table S3: linear decay from learning_rate to min_learning_rate over cfg.epochs."""
    frac = min(max(epoch / max(cfg.epochs - 1, 1), 0.0), 1.0)
    p = cfg.ppo
    if frac >= 1.0:
        return p.min_learning_rate
    return max(p.min_learning_rate, p.learning_rate + frac * (p.min_learning_rate - p.learning_rate))


@dataclass
class UpdateStats:
    loss_policy: float
    loss_value: float
    entropy: float
    kl: float
    clip_fraction: float
    lr: float
    symmetry_loss: float | None = None


class PPO:
    """Holds the loss modules, the optimizer and the learning-rate schedule."""

    def __init__(self, cfg: TrainConfig, actor, critic, actor_net, symmetry: SymmetryMaps | None = None):
        """`symmetry`: the robot's observation and action reflections, needed (and only
        used) when `cfg.symmetry` is augment or loss."""
        if cfg.symmetry != "none" and symmetry is None:
            raise ValueError(f"symmetry={cfg.symmetry!r} needs the robot's SymmetryMaps")
        self.cfg = cfg
        self.symmetry = symmetry
        p = cfg.ppo
        self.actor_net = actor_net
        self.advantage = GAE(gamma=p.gamma, lmbda=p.lam, value_network=critic, average_gae=False)
        self.loss = ClipPPOLoss(
            actor_network=actor,
            critic_network=critic,
            clip_epsilon=p.clip,
            entropy_coeff=p.entropy_coef,
            critic_coeff=p.value_coef,
            loss_critic_type="l2",
            normalize_advantage=p.normalize_advantage,
        )
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=p.learning_rate)
        if p.clip_gradients == "joint":
            self.clip_groups = [list(self.loss.parameters())]
        else:
            self.clip_groups = [list(actor.parameters()), list(critic.parameters())]
            trained = {id(t) for t in self.loss.parameters()}
            assert {id(t) for group in self.clip_groups for t in group} == trained, "loss trains other tensors"
        # The analytic KL needs the current policy's Gaussian on each minibatch; the loss
        # computes it anyway, so a forward hook, set only around the loss call (not during
        # collection), keeps that output instead of a second forward pass (which cost ~+25%
        # update time). Same parameters, input and precision: same values.
        self._loss_policy_output: tuple[torch.Tensor, torch.Tensor] | None = None
        self.scheduler = KLAdaptiveLR(
            self.optimizer, target_kl=p.desired_kl, factor=p.kl_factor,
            min_lr=p.min_learning_rate, max_lr=p.learning_rate,
        )

    def update(self, batch: TensorDictBase, epoch: int) -> UpdateStats:
        cfg, p = self.cfg, self.cfg.ppo
        ceiling = linear_lr_ceiling(cfg, epoch)
        self.scheduler.max_lr = ceiling
        for group in self.optimizer.param_groups:
            group["lr"] = min(group["lr"], ceiling)

        with torch.no_grad():
            self.advantage(batch)
        # only what the loss reads: indexing every key of the collected batch (episode
        # statistics, next-step copies) for each minibatch cost ~0.14 s of a 1.5 s update
        flat = batch.select(*MINIBATCH_KEYS).reshape(-1)
        n = flat.shape[0]
        mb_size = minibatch_size(n, p.minibatches)
        sums = {"loss_policy": 0.0, "loss_value": 0.0, "entropy": 0.0, "kl": 0.0, "clip_fraction": 0.0, "sym": 0.0}
        count = 0
        for _ in range(p.learning_epochs):
            order = torch.randperm(n)
            for k in range(p.minibatches):
                mb = flat[order[k * mb_size : (k + 1) * mb_size]]
                if cfg.symmetry == "augment":
                    mb = torch.cat([mb, mirror_minibatch(mb, self.symmetry)], 0)
                out, current = self._loss_with_policy_output(mb)
                kl = self._kl(mb, out, current)
                loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                sym = None
                if cfg.symmetry == "loss":
                    sym = symmetry_loss(self.actor_net, mb.get("observation"), self.symmetry)
                    loss = loss + cfg.symmetry_coef * sym
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                for group in self.clip_groups:
                    torch.nn.utils.clip_grad_norm_(group, p.max_grad_norm)
                self.optimizer.step()
                self.scheduler.step(kl=kl)
                sums["loss_policy"] += float(out["loss_objective"].detach())
                sums["loss_value"] += float(out["loss_critic"].detach())
                sums["entropy"] += float(out["entropy"].detach())
                sums["kl"] += float(kl)
                sums["clip_fraction"] += float(out["clip_fraction"].detach())
                sums["sym"] += float(sym.detach()) if sym is not None else 0.0
                count += 1
        avg = {k: v / count for k, v in sums.items()}
        return UpdateStats(
            loss_policy=avg["loss_policy"], loss_value=avg["loss_value"], entropy=avg["entropy"], kl=avg["kl"],
            clip_fraction=avg["clip_fraction"], lr=self.optimizer.param_groups[0]["lr"],
            symmetry_loss=avg["sym"] if cfg.symmetry == "loss" else None,
        )

    def _loss_with_policy_output(self, mb: TensorDictBase):
        """The loss on `mb`, and the current policy's (loc, scale) that it computed (analytic KL only)."""
        if self.cfg.ppo.kl_estimator != "analytic":
            return self.loss(mb), None
        self._loss_policy_output = None
        hook = self.actor_net.register_forward_hook(self._keep_policy_output)
        try:
            out = self.loss(mb)
        finally:
            hook.remove()
        return out, self._loss_policy_output

    def _keep_policy_output(self, module, inputs, output) -> None:
        loc, scale = output
        self._loss_policy_output = (loc.detach(), scale.detach())

    def _kl(self, mb: TensorDictBase, out: TensorDictBase | None,
            current: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """KL(behaviour || current policy) on this minibatch, before its gradient step.
        `current`: the current policy's (loc, scale) on `mb` if already computed."""
        if self.cfg.ppo.kl_estimator == "sample":
            return out["kl_approx"].detach().abs()
        if current is None:
            with torch.no_grad():
                current = self.actor_net(mb.get("observation"))
        loc, scale = current
        return gaussian_kl(mb.get("loc"), mb.get("scale"), loc.float(), scale.float()).mean()

    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        """Adam's moments and the current learning rate from `d`; the KL rule's settings stay
        this config's (an earlier stage's, or an edited config resumed with --accept-changes,
        must not bring its own)."""
        self.optimizer.load_state_dict(d["optimizer"])
        self.scheduler.load_state_dict(d["scheduler"])
        p = self.cfg.ppo
        self.scheduler.target_kl, self.scheduler.factor, self.scheduler.min_lr = p.desired_kl, p.kl_factor, p.min_learning_rate


def gaussian_kl(loc_p: torch.Tensor, scale_p: torch.Tensor, loc_q: torch.Tensor, scale_q: torch.Tensor) -> torch.Tensor:
    """KL(p || q) of diagonal Gaussians, summed over the last (action) dimension."""
    var_p, var_q = scale_p**2, scale_q**2
    return (torch.log(scale_q / scale_p) + (var_p + (loc_p - loc_q) ** 2) / (2 * var_q) - 0.5).sum(-1)


# what a minibatch carries into the loss (ClipPPOLoss with precomputed GAE) and the analytic KL
MINIBATCH_KEYS = ("observation", "action", "loc", "scale", "action_log_prob", "advantage", "value_target", "state_value")


def minibatch_size(samples: int, minibatches: int) -> int:
    """Samples per minibatch; every sample is used, so the split must be exact (TrainConfig
    refuses a config whose epoch does not split; this never drops a remainder silently)."""
    if samples % minibatches:
        raise ValueError(f"{minibatches} minibatches do not split a batch of {samples} samples")
    return samples // minibatches


def mirror_minibatch(mb: TensorDictBase, maps: SymmetryMaps) -> TensorDictBase:
    """The mirror image of a minibatch (keys MINIBATCH_KEYS): mirrored observations, actions and
    action statistics; the same advantages and value targets (a reflected state is worth the
    same) and, as in rsl_rl's augmentation, the same behaviour log-probabilities."""
    return TensorDict(
        {
            "observation": maps.observation(mb.get("observation")),
            "action": maps.action(mb.get("action")),
            "loc": maps.action(mb.get("loc")),
            "scale": maps.action(mb.get("scale")).abs(),
            **{k: mb.get(k) for k in ("action_log_prob", "advantage", "value_target", "state_value")},
        },
        batch_size=mb.batch_size,
    )


def symmetry_loss(actor_net, obs: torch.Tensor, maps: SymmetryMaps) -> torch.Tensor:
    """Mean squared equivariance error of the policy mean: ||pi(M s) - M_a pi(s)||^2."""
    return ((actor_net.act(maps.observation(obs)) - maps.action(actor_net.act(obs))) ** 2).sum(-1).mean()

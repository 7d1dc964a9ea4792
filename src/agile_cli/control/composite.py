"""The composite controller of the paper (Fig. 5E, 7, 8) as tensor modules: the trained
policy, its mirror-world network and the roll-angle selector.

A policy trained by RL is often better at recovering toward one side than the other
("data symmetry loss"); the impact test (`symmetry.impact_test`) finds that *advantage
side*. The mirror-world network runs the same policy in the mirror world: mirror the
state, apply the policy, mirror the action back (Fig. 8),

    pi_mirror(s) = M_a pi(M_s s),

so a robot in trouble on its weak side appears to the policy as a robot on its strong
side. The composite controller (Fig. 5E) runs the original policy while the robot is on
the advantage side and the mirror-world network while it is on the other side, chosen by
the sign of the roll angle with hysteresis ("whether the roll angle is greater than 0 ...
combined with hysteresis to prevent frequent network switching").

Roll convention (checked by the tests on the simulator): roll is the rotation about the
trunk's forward axis, computed from the body-frame gravity direction g_b of the
observation as roll = atan2(-g_y, -g_z). roll > 0 means the right side is down (the trunk
leans to the right); roll < 0 means the left side is down (leaning left). A lateral push
to the left (v_y > 0) makes the trunk roll over its left feet: the roll goes negative.

Advantage mapping (Fig. 7D-F): a left-advantage policy "performs well when the robot
moves to the left", i.e. while roll < 0, so the original network runs there; when the
robot moves or leans to the right (roll > 0), its mirror image moves to the left, which
is the policy's strong side, so the mirror-world network runs. For a right-advantage
policy it is the other way round. Sides are encoded as in the rest of the code base
(`env.core.command_side`): +1 = left, -1 = right, so `lean = -roll * advantage` is
positive when the robot leans toward its advantage side.

Hysteresis: the selector switches to the original network only when lean > band and to
the mirror network only when lean < -band; inside [-band, band] the previous choice
stays, so the roll oscillation of a normal trot around 0 does not make the networks
chatter. Every selector starts (and restarts after `reset_selector`) on the original
network, which is the plain trained policy until a disturbance drives the robot to its
weak side.

Mirror layers are the dense signed permutation matrices of `env.mirror` (built from
the observation layout, not typed by hand), frozen `nn.Linear` layers without bias, as
in Fig. 8. Everything here is tensor code, so the controller exports with torch.export
(to ONNX or a .pt2 program); `CompositeController.act_with_state` is the stateless form (the
selector state as explicit input and output) an exporter can wrap.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import torch
from torch import nn

from agile_cli.env.mirror import ACTION_MIRROR, SignedPermutation, observation_mirror
from agile_cli.env.observation import ACTION_SIZE, OBS_LAYOUT, ObservationLayout
from agile_cli.rl.actor_critic import ActorMean
from agile_cli.rl.config import TrainConfig

Side = Literal["left", "right"]
SIDE_SIGN: dict[str, float] = {"left": 1.0, "right": -1.0}  # the code base's side convention
DEFAULT_BAND = 0.05  # rad (~2.9 deg); the paper gives none, see `symmetry.mirror_world.mirror_stage`


# ----------------------------------------------------------------------------- layers
def mirror_layer(mirror: SignedPermutation) -> nn.Linear:
    """A frozen, bias-free linear layer computing the signed permutation `mirror`.

    nn.Linear computes x W^T for row vectors x, and M x for a column vector is x M^T, so
    the weight is M itself.
    """
    size = len(mirror.perm)
    layer = nn.Linear(size, size, bias=False)
    with torch.no_grad():
        layer.weight.copy_(torch.as_tensor(mirror.matrix(), dtype=torch.float32))
    layer.weight.requires_grad_(False)
    return layer


def deterministic_policy(actor: ActorMean) -> nn.Sequential:
    """obs -> action mean, the deployed policy: the same modules as `ActorMean.act`
    (normalizer, then the MLP), as one module whose forward is the policy."""
    return nn.Sequential(actor.normalizer, actor.net)


class MirrorWorldPolicy(nn.Module):
    """pi_mirror(s) = M_a pi(M_s s): the trained policy acting in the mirror world (Fig. 8)."""

    def __init__(self, policy: nn.Module, layout: ObservationLayout = OBS_LAYOUT):
        super().__init__()
        self.state_mirror = mirror_layer(observation_mirror(layout))
        self.policy = policy
        self.action_mirror = mirror_layer(ACTION_MIRROR)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.action_mirror(self.policy(self.state_mirror(obs)))


# ----------------------------------------------------------------------------- selector
def roll_from_gravity(gravity_body: torch.Tensor) -> torch.Tensor:
    """Roll angle (rad) from the body-frame unit gravity vector(s) (..., 3).

    roll = atan2(-g_y, -g_z): 0 upright, > 0 right side down, < 0 left side down.
    """
    return torch.atan2(-gravity_body[..., 1], -gravity_body[..., 2])


def select(roll: torch.Tensor, mirror_active: torch.Tensor, band: float, advantage: float) -> torch.Tensor:
    """The selector's next state: True where the mirror-world network is to act.

    roll: (N,) rad; mirror_active: (N,) bool, the current state; band: half-width of the
    hysteresis band (rad); advantage: +1.0 for a left-advantage policy, -1.0 for right.
    A pure function of its inputs, so an exported controller can carry the state outside.
    """
    lean = -roll * advantage  # > 0: leaning toward the advantage side
    to_mirror = lean < -band
    to_original = lean > band
    return (mirror_active | to_mirror) & ~to_original


class CompositeController(nn.Module):
    """The deployed controller of Fig. 5E: trained policy, mirror-world network, selector.

    `forward(obs)` (N, layout size) -> actions (N, 12) also advances the per-environment selector
    state held in the buffer `mirror_active` (N,), so a batch of robots can be evaluated
    at once; N is fixed by `num_envs` (change it with `resize`). Both networks are
    evaluated for every row and the selector picks per row: branch-free tensor code that
    scripts and exports, at the price of a second small MLP pass.
    """

    def __init__(self, policy: nn.Module, advantage: Side, band: float = DEFAULT_BAND,
                 num_envs: int = 1, layout: ObservationLayout = OBS_LAYOUT):
        super().__init__()
        if advantage not in SIDE_SIGN:
            raise ValueError(f"advantage must be 'left' or 'right', got {advantage!r}")
        if band < 0:
            raise ValueError(f"band must be >= 0 rad, got {band}")
        self.policy = policy
        self.mirror = MirrorWorldPolicy(policy, layout)
        self.advantage = SIDE_SIGN[advantage]
        self.band = float(band)
        gravity = layout.slice("gravity")
        self.gravity_start = gravity.start
        self.gravity_stop = gravity.stop
        self.register_buffer("mirror_active", torch.zeros(num_envs, dtype=torch.bool))

    def act_with_state(self, obs: torch.Tensor, mirror_active: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Actions and the next selector state for explicit state `mirror_active` (N,) bool."""
        roll = roll_from_gravity(obs[:, self.gravity_start:self.gravity_stop])
        active = select(roll, mirror_active, self.band, self.advantage)
        actions = torch.where(active.unsqueeze(-1), self.mirror(obs), self.policy(obs))
        return actions, active

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.shape[0] != self.mirror_active.shape[0]:
            raise RuntimeError("CompositeController: batch size differs from num_envs; call resize() first")
        actions, active = self.act_with_state(obs, self.mirror_active)
        self.mirror_active.copy_(active)
        return actions

    def reset_selector(self, mask: torch.Tensor) -> None:
        """Back to the original network where `mask` (N,) bool is True (new episodes)."""
        self.mirror_active.masked_fill_(mask, False)

    def resize(self, num_envs: int) -> None:
        """A fresh selector state (all on the original network) for `num_envs` robots."""
        self.mirror_active = torch.zeros(num_envs, dtype=torch.bool, device=self.mirror_active.device)


# ----------------------------------------------------------------------------- files
def composite_payload(actor: ActorMean, advantage: Side, band: float, train_config: dict[str, Any],
                      *, policy_source: str, impact_test: dict[str, Any]) -> dict[str, Any]:
    """What `composite.pt` holds: only tensors, numbers, strings, lists and dicts, so it
    loads with `torch.load(weights_only=True)`."""
    return {
        "actor": actor.state_dict(),
        "advantage": advantage,
        "band": float(band),
        "config": train_config,
        "obs_layout": TrainConfig.model_validate(train_config).env.obs_layout.as_dict(),
        "policy_source": policy_source,
        "impact_test": impact_test,
    }


def load_composite(path: Path, num_envs: int = 1) -> tuple[CompositeController, dict[str, Any]]:
    """The composite controller saved by the mirror stage, and the file's payload (no check
    against the run's current policy: `run.Run.composite_payload` does that)."""
    payload = torch.load(Path(path), weights_only=True, map_location="cpu")
    return composite_from_payload(payload, num_envs), payload


def composite_from_payload(payload: dict[str, Any], num_envs: int = 1) -> CompositeController:
    """The composite controller a `composite_payload` describes."""
    cfg = TrainConfig.model_validate(payload["config"])
    layout = cfg.env.obs_layout
    actor = ActorMean(layout.size, ACTION_SIZE, tuple(cfg.network.hidden), cfg.ppo.init_noise_std)
    actor.load_state_dict(payload["actor"])
    actor.eval()
    return CompositeController(deterministic_policy(actor), payload["advantage"], payload["band"], num_envs, layout)

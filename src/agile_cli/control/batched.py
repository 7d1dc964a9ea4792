"""Controllers as the simulator drives them: numpy observations (N, 48; 51 with the filtered tracking error) in, actions (N, 12) out.

Every experiment, the impact test, the parity check, play and the benches talk to this
protocol: `act(obs)` for a batch of robots, and `reset(mask)` where the robots marked
True start new episodes (a stateful controller clears their state there; a reset with
a mask of another size gives a fresh state for that many robots).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch
from torch import nn

from agile_cli.control.composite import CompositeController


class Controller(Protocol):
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (N, 12) for observations (N, 48)."""
        ...

    def reset(self, mask: np.ndarray) -> None:
        """Robots where `mask` (N,) is True start new episodes."""
        ...


class PolicyController:
    """A trained actor's mean action (`ActorMean.act`): what a deployed policy runs. No state."""

    def __init__(self, actor: nn.Module):
        self.actor = actor

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.actor.act(torch.as_tensor(obs, dtype=torch.float32)).numpy().astype(np.float64)

    def reset(self, mask: np.ndarray) -> None:
        del mask  # stateless


class CompositeBatchController:
    """The composite controller (`control.composite.CompositeController`) with one selector
    state per robot, kept in the module's buffer."""

    def __init__(self, module: CompositeController):
        self.module = module

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.module(torch.as_tensor(obs, dtype=torch.float32)).numpy().astype(np.float64)

    def reset(self, mask: np.ndarray) -> None:
        if len(mask) != self.module.mirror_active.shape[0]:
            self.module.resize(len(mask))
        self.module.reset_selector(torch.as_tensor(np.asarray(mask, dtype=bool)))

"""What the evaluation suite drives the robots with: a small controller protocol.

Every experiment talks to a `Controller`: `act(obs)` maps the batch's observations
(N, 48) to actions (N, 12), and `reset(mask)` tells a stateful controller that the
robots where `mask` is True start new episodes. Each experiment calls `reset` once with
an all-True mask of its batch size before its first step, so a controller can size its
per-robot state there.

Two controllers come from a run directory (`make_controller`):
  policy     the trained actor's deterministic action (stateless);
  composite  the mirror-world composite controller of the mirror stage
             (`RUN/mirror/composite.pt`), whose per-robot network selector is state.
Tests drive the suite with scripted controllers that follow the same protocol.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Protocol

import numpy as np
import torch
from torch import nn

from agile_cli.choices import CONTROLLERS
from agile_cli.env.config import EnvConfig
from agile_cli.errors import AgileError
from agile_cli.evaluation.quick import policy_actions
from agile_cli.run.run import COMPOSITE_FILE, Run

CONTROLLER_KINDS: tuple[str, ...] = CONTROLLERS
ControllerKind = Literal[CONTROLLERS]


class Controller(Protocol):
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (N, 12) for observations (N, 48)."""
        ...

    def reset(self, mask: np.ndarray) -> None:
        """Robots where `mask` (N,) is True start new episodes."""
        ...


class ControllerError(AgileError):
    """A controller cannot be built from the run; the message says what to do."""


class PolicyController:
    """The trained actor's mean action: what a deployed policy runs. It has no state."""

    def __init__(self, actor: nn.Module):
        self.actor = actor

    def act(self, obs: np.ndarray) -> np.ndarray:
        return policy_actions(self.actor, obs)

    def reset(self, mask: np.ndarray) -> None:
        del mask  # stateless


class CompositeControllerAdapter:
    """numpy in, numpy out around `symmetry.mirror_world.CompositeController`.

    The composite controller keeps one selector state per robot in a buffer of fixed
    size; a reset with a mask of another size (a new experiment's batch) resizes it.
    """

    def __init__(self, module: nn.Module):
        self.module = module

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.module(torch.as_tensor(obs, dtype=torch.float32)).numpy().astype(np.float64)

    def reset(self, mask: np.ndarray) -> None:
        if len(mask) != self.module.mirror_active.shape[0]:
            self.module.resize(len(mask))
        self.module.reset_selector(torch.as_tensor(np.asarray(mask, dtype=bool)))


def make_controller(run_dir: Path, kind: ControllerKind = "policy") -> tuple[Controller, EnvConfig, str]:
    """The run's controller of `kind`, the run's environment config and the file it came from.
    The composite is checked against the run's current policy (`Run.composite_payload`),
    as the export does: a stale composite is refused, never evaluated."""
    run = Run(Path(run_dir))
    if kind not in CONTROLLER_KINDS:
        raise ControllerError(f"unknown controller {kind!r}; choose one of {', '.join(CONTROLLER_KINDS)}")
    if kind == "policy":
        actor, cfg, source = run.load_policy()
        return PolicyController(actor), cfg.env, source
    env_cfg = run.config().env
    path = run.stage_dir("mirror") / COMPOSITE_FILE
    if not run.is_complete("mirror"):
        raise ControllerError(
            f"{path} does not exist: the mirror stage has not been run for {run.name}; "
            "run the impact test and the mirror stage first, or evaluate with --controller policy"
        )
    try:
        from agile_cli.symmetry.mirror_world import composite_from_payload
    except ImportError as e:
        raise ControllerError(f"the composite controller is not available in this installation ({e})") from None
    module = composite_from_payload(run.composite_payload())
    module.eval()
    return CompositeControllerAdapter(module), env_cfg, str(path)

"""The run's controller of a kind: the one way evaluation, export, the symmetry evaluation,
play and the benches get what a run deploys.

    controller = load_controller(run_dir, "composite")   # or "policy", or None: the run's best
    controller.reset(np.ones(n, bool))
    actions = controller.act(obs)                          # (n, 48) -> (n, 12), numpy
    controller.kind, controller.source, controller.cfg     # what it is, the file, the run's config

policy     the trained actor's deterministic action (the curriculum's if finished, else
           train's, else the latest checkpoint: `Run.policy_path`);
composite  the mirror stage's composite controller (`RUN/mirror/composite.pt`), checked
           against the run's current policy: a stale composite is refused, never used.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from agile_cli.choices import CONTROLLERS
from agile_cli.control.batched import CompositeBatchController, PolicyController
from agile_cli.control.composite import SIDE_SIGN, CompositeController, composite_from_payload
from agile_cli.errors import AgileError
from agile_cli.rl.actor_critic import ActorMean
from agile_cli.rl.config import TrainConfig
from agile_cli.run.layout import COMPOSITE_FILE
from agile_cli.run.run import Run


class ControllerError(AgileError):
    """A controller cannot be built from the run; the message says what to do."""


@dataclass
class RunController:
    """A run's controller, batched and stateful (`control.batched.Controller`), with its origin."""

    kind: str  # "policy" or "composite"
    actor: ActorMean  # the run's served policy (inside the composite too)
    composite: CompositeController | None
    cfg: TrainConfig  # the run's config (its env is what the policy was trained on)
    policy_source: Path
    composite_source: Path | None

    def __post_init__(self) -> None:
        self._batch = PolicyController(self.actor) if self.composite is None else CompositeBatchController(self.composite)

    @property
    def source(self) -> str:
        """The file the controller came from (the composite's, or the policy's)."""
        return str(self.composite_source or self.policy_source)

    @property
    def trained_on(self) -> tuple[str, ...]:
        """The terrains the served policy trained on: the train stage's ground, and the
        curriculum's terrains when it is the curriculum's policy (all the stage planned,
        reached or not: a terrain it may have seen is not judged as unseen)."""
        terrains = [self.cfg.env.terrain]
        if self.policy_source.parent.name == "curriculum":
            terrains += [t for t in self.cfg.curriculum.walked_terrains if t not in terrains]
        return tuple(terrains)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self._batch.act(obs)

    def reset(self, mask: np.ndarray) -> None:
        self._batch.reset(mask)

    @torch.no_grad()
    def act_with_state(self, obs: torch.Tensor, mirror_active: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Stateless form: actions and the next selector state (bool) for an explicit state
        (always False for the plain policy), as the exported model computes them."""
        if self.composite is None:
            return self.actor.act(obs), torch.zeros_like(mirror_active)
        return self.composite.act_with_state(obs, mirror_active)

    @property
    def advantage(self) -> str | None:
        if self.composite is None:
            return None
        return next(side for side, sign in SIDE_SIGN.items() if sign == self.composite.advantage)

    @property
    def band(self) -> float | None:
        return None if self.composite is None else self.composite.band


def load_controller(run_dir: Path, kind: str | None = None) -> RunController:
    """The run's controller of `kind`; None: the composite if the mirror stage is complete,
    else the policy."""
    run = Run.open(run_dir)
    if kind is None:
        kind = "composite" if run.is_complete("mirror") else "policy"
    if kind not in CONTROLLERS:
        raise ControllerError(f"unknown controller {kind!r}; choose one of {', '.join(CONTROLLERS)}")
    served = run.load_policy()
    actor, cfg, source = served
    if kind == "policy":
        return RunController("policy", actor, None, cfg, Path(source), None)
    path = run.stage_dir("mirror") / COMPOSITE_FILE
    if not run.is_complete("mirror"):
        raise ControllerError(
            f"{path} does not exist: the mirror stage has not been run for {run.name}; "
            "run the impact test and the mirror stage first, or evaluate with --controller policy")
    composite = composite_from_payload(run.composite_payload(served))  # RunError if stale
    composite.eval()
    return RunController("composite", actor, composite, cfg, Path(source), path)

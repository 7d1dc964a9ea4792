"""What the evaluation suite drives the robots with: any `control.batched.Controller`
(`act(obs)`, `reset(mask)`). Each experiment calls `reset` once with an all-True mask of
its batch size before its first step, so a controller can size its per-robot state there.

A run's own controllers (policy, composite) come from `run.controller.load_controller`,
the one way every command gets them; tests drive the suite with scripted controllers
that follow the same protocol.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from agile_cli.choices import CONTROLLERS
from agile_cli.control.batched import Controller
from agile_cli.env.config import EnvConfig
from agile_cli.run.controller import load_controller

ControllerKind = Literal[CONTROLLERS]


def make_controller(run_dir: Path, kind: ControllerKind = "policy") -> tuple[Controller, EnvConfig, str]:
    """The run's controller of `kind`, the run's environment config and the file it came from."""
    controller = load_controller(run_dir, kind)
    return controller, controller.cfg.env, controller.source

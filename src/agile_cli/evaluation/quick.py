"""`agile evaluate RUN --quick`: forward-speed tracking and falls on flat ground.

All commands run at once in one batch (`envs_per_command` robots each) on the nominal
model: no domain randomization, no pushes, no observation noise, deterministic actions.
A robot that falls is counted and its later samples are ignored (no reset).
"""

from __future__ import annotations

import numpy as np
import torch

from agile_cli.control.batched import Controller
from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig

QUICK_SPEEDS = (0.5, 1.0, 1.5)


@torch.no_grad()
def quick_evaluate(controller: Controller, env_cfg: EnvConfig, *, speeds=QUICK_SPEEDS, envs_per_command: int = 32,
                   duration_s: float = 8.0, settle_s: float = 2.0, seed: int = 12345) -> dict[str, dict[str, float]]:
    """`controller`: any `control.batched.Controller` (a run's, `run.controller.load_controller`)."""
    if envs_per_command < 1:
        raise ValueError(f"envs_per_command must be at least 1, got {envs_per_command}")
    n = len(speeds) * envs_per_command
    cfg = env_cfg.nominal(n, duration_s=duration_s)
    sim = A1Batch(cfg, seed)  # first: it refuses a batch the memory cannot hold, before anything is allocated
    controller.reset(np.ones(n, dtype=bool))
    command = np.zeros((n, 3))
    command[:, 0] = np.repeat(np.asarray(speeds, dtype=float), envs_per_command)
    obs = sim.set_command(command)
    steps = int(round(duration_s / cfg.control_dt))
    settle = int(round(settle_s / cfg.control_dt))
    alive = np.ones(n, dtype=bool)
    err_sum = np.zeros(n)
    bias_sum = np.zeros(n)  # signed: whether a robot runs slow or fast, not only by how much
    err_count = np.zeros(n)
    for t in range(steps):
        r = sim.step(controller.act(obs))
        obs = r.obs
        alive &= ~r.terminated
        if t >= settle:
            vx = r.obs[:, 0]  # no observation noise here: the true body-frame vx
            err_sum += np.where(alive, np.abs(vx - command[:, 0]), 0.0)
            bias_sum += np.where(alive, vx - command[:, 0], 0.0)
            err_count += alive
    sim.close()
    out = {}
    for i, speed in enumerate(speeds):
        sl = slice(i * envs_per_command, (i + 1) * envs_per_command)
        count = err_count[sl].sum()
        out[f"{speed:.1f}"] = {
            "abs_vx_err": float(err_sum[sl].sum() / count) if count else None,
            "vx_bias": float(bias_sum[sl].sum() / count) if count else None,  # mean vx - command
            "fall_rate": float(1.0 - alive[sl].mean()),
        }
    return out

"""`agile evaluate-symmetry RUN`: does the mirror-world controller fix the weak side?

What: the impact test's push protocol (same settle time, push interval and pushes per
test) at one V_max, with `tests_per_side` tests pushed to the left and as many to the
right, run once with the plain trained policy and once with the composite controller of
the mirror stage. Both runs use the same seeds, so the two controllers face identical
initial states and identical push magnitudes (common random numbers: the difference in
falls is the controllers', not the draws'). Reported per controller and side: falls,
tests, fall rate and its 95% Wilson confidence interval.

It also measures how far the trained policy is from being mirror-symmetric, the residual
||pi(M s) - M_a pi(s)|| (Euclidean norm over the 12 actions), on the observations the
robots visited during both runs: a perfectly symmetric policy has residual 0 and then
gains nothing from the mirror world.

V_max defaults to the V_max of the impact test's deciding round, where the asymmetry
showed. The result goes to `RUN/evaluate/symmetry.json` (no stage marker: the evaluate
stage's marker belongs to the full evaluation suite).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from agile_cli.control.batched import CompositeBatchController
from agile_cli.control.composite import CompositeController
from agile_cli.env.batched import A1Batch
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.evaluation.experiments.result import wilson_interval
from agile_cli.run.controller import load_controller
from agile_cli.run.stages import require_complete, stage_dir
from agile_cli.symmetry.impact_test import ImpactTestConfig, Policy, push_test_env_config, read_result, run_push_tests
from agile_cli.tracking.manifest import write_json_atomic

REPORT_FILE = "symmetry.json"


def side_stats(fell: np.ndarray, push_sign: np.ndarray) -> dict[str, dict[str, Any]]:
    """Falls, tests, rate and 95% CI of the left- and right-pushed tests."""
    out = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        tests = int((push_sign == sign).sum())
        falls = int((fell & (push_sign == sign)).sum())
        lo, hi = wilson_interval(falls, tests)
        out[side] = {"falls": falls, "tests": tests, "rate": falls / tests if tests else None, "ci95": [lo, hi]}
    return out


@torch.no_grad()
def symmetry_residual(controller: CompositeController, obs: np.ndarray) -> dict[str, float | int]:
    """||pi(M s) - M_a pi(s)|| over the states `obs` (k, 48): mean, max, and for scale the
    mean ||pi(s)||."""
    s = torch.as_tensor(obs, dtype=torch.float32)
    mirror = controller.mirror
    action = controller.policy(s)
    residual = torch.linalg.vector_norm(controller.policy(mirror.state_mirror(s)) - mirror.action_mirror(action), dim=1)
    norm = torch.linalg.vector_norm(action, dim=1)
    return {"mean": float(residual.mean()), "max": float(residual.max()), "states": int(len(s)),
            "mean_action_norm": float(norm.mean())}


def numpy_policy(module: nn.Module) -> Policy:
    """A torch policy module as the numpy callable the push tests drive."""

    @torch.no_grad()
    def act(obs: np.ndarray) -> np.ndarray:
        return module(torch.as_tensor(obs, dtype=torch.float32)).numpy().astype(np.float64)

    return act


def evaluate_symmetry(run_dir: Path, *, tests_per_side: int = 60, v_max: float | None = None,
                      seed: int = 2024, record_every: int = 5) -> dict[str, Any]:
    """Fall rates by side, plain vs composite, and the symmetry residual; see the module
    docstring. Needs a complete mirror stage (StageError otherwise). record_every: keep
    every k-th step's observations for the residual."""
    run_dir = Path(run_dir)
    require_complete(run_dir, "mirror")
    n = 2 * tests_per_side
    controller = load_controller(run_dir, "composite")  # refused if stale
    composite = controller.composite
    composite.resize(n)
    impact = read_result(run_dir)
    protocol = ImpactTestConfig.model_validate({**impact.config.model_dump(), "seed": seed})
    v_max = impact.v_max if v_max is None else v_max
    push_sign = np.where(np.arange(n) % 2 == 0, -1.0, 1.0)
    env_cfg = push_test_env_config(controller.cfg.env, protocol, n)
    visited: list[np.ndarray] = []
    step = 0

    def record(obs: np.ndarray) -> None:
        nonlocal step
        if step % record_every == 0:
            visited.append(obs.copy())
        step += 1

    def run(act: Policy, on_reset: Callable[[np.ndarray], None] | None = None) -> np.ndarray:
        sim = A1Batch(env_cfg, seed=seed)
        try:
            return run_push_tests(sim, act, push_sign, v_max, protocol, seeded_rng(seed, "push_test_magnitudes"),
                                  on_reset=on_reset, on_obs=record)
        finally:
            sim.close()

    plain_fell = run(numpy_policy(composite.policy))  # the composite's own copy of the policy: the same network
    both = CompositeBatchController(composite)
    composite_fell = run(both.act, on_reset=both.reset)
    report = {
        "run": str(run_dir),
        "policy": str(controller.policy_source),
        "advantage": controller.advantage,
        "band": controller.band,
        "v_max": v_max,
        "tests_per_side": tests_per_side,
        "protocol": protocol.model_dump(mode="json", include={"interval_s", "pushes_per_test", "settle_s", "seed"}),
        "plain": side_stats(plain_fell, push_sign),
        "composite": side_stats(composite_fell, push_sign),
        "residual": symmetry_residual(composite, np.concatenate(visited)),
    }
    out = stage_dir(run_dir, "evaluate")
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / REPORT_FILE, report)
    return report


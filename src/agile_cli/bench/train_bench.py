"""`make bench-train`: train on flat ground for a wall-clock budget, then measure.

Reports the time per epoch split into collection and update, steps/s, and the quick
policy check (`agile evaluate --quick`): mean |vx error| and fall rate at 0.5/1/1.5 m/s.
"""

from __future__ import annotations

import os
import platform
import shutil
import time
from pathlib import Path

import numpy as np

from agile_cli.control.batched import PolicyController
from agile_cli.evaluation.quick import quick_evaluate
from agile_cli.pipeline import runs
from agile_cli.rl.config import resolve_config
from agile_cli.rl.runner import Trainer
from agile_cli.tracking.manifest import MetricsLog


def bench_train(preset: str, seed: int, budget_s: float, run_dir: Path, epochs: int = 100_000) -> dict:
    cfg = resolve_config(preset, seed=seed)
    # the lr decays over the epochs that fit the budget: estimate them from the preset's figure
    cfg = cfg.model_copy(update={"epochs": min(epochs, cfg.epochs)})
    run_dir = Path(run_dir)
    if run_dir.exists():
        shutil.rmtree(run_dir)
    t0 = time.perf_counter()
    # a real run (manifest, stage marker if all epochs fit): later stages can use it
    runs.start_training(cfg, run_dir, time_budget_s=budget_s, reporter=lambda r: print(
        f"epoch {r['epoch']:4d} reward {r['mean_reward']:+.3f} |vx err| {r['err_vx']:.3f} falls "
        f"{(r['fall_rate'] or 0):.0%} collect {r['time_collect']:.2f}s update {r['time_update']:.2f}s", flush=True))
    wall = time.perf_counter() - t0
    recs = MetricsLog.read(run_dir / "metrics.jsonl")
    actor, _, _ = runs.load_policy(run_dir)
    quick = quick_evaluate(PolicyController(actor), cfg.env)
    collect = np.array([r["time_collect"] for r in recs])
    update = np.array([r["time_update"] for r in recs])
    return {
        "preset": preset, "seed": seed, "budget_s": budget_s, "wall_s": wall, "epochs": len(recs),
        "samples_per_epoch": cfg.samples_per_epoch,
        "epoch_time_s": float((collect + update).mean()), "collect_s": float(collect.mean()), "update_s": float(update.mean()),
        "steps_per_s": float(cfg.samples_per_epoch / (collect + update).mean()),
        "collect_steps_per_s": float(cfg.samples_per_epoch / collect.mean()),
        "final_reward": recs[-1]["mean_reward"], "quick": quick,
        "target_met": bool(quick["1.0"]["abs_vx_err"] is not None and quick["1.0"]["abs_vx_err"] < 0.15
                           and quick["1.0"]["fall_rate"] < 0.05),
        "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine()},
        "run_dir": str(run_dir),
    }


def bench_update(num_envs: int = 4096, steps: int = 24, repeats: int = 2, seed: int = 0) -> dict:
    """Time one PPO update (all epochs and minibatches) on a paper-size batch (Table S3)."""
    import torch

    cfg = resolve_config("paper", seed=seed, overrides=[f"env.num_envs={num_envs}", f"steps_per_env={steps}"])
    trainer = Trainer(cfg, Path("/tmp") / f"agile-bench-update-{os.getpid()}")
    batch = next(iter(trainer.collector))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        trainer.ppo.update(batch.clone(), epoch=0)
        times.append(time.perf_counter() - t0)
    trainer.close()
    return {"samples": int(batch.numel()), "epochs": cfg.ppo.epochs, "minibatches": cfg.ppo.minibatches,
            "update_s": min(times), "torch_threads": torch.get_num_threads(), "cpus": os.cpu_count()}

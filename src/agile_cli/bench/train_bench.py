"""`make bench-train`: train on flat ground for a wall-clock budget, then account for the time.

Per epoch (means over the epochs that ran):
  collect_s         the Collector's batch: env steps (physics, observation, reward, resets) and policy
  update_s          the PPO update (every pass and minibatch) and the normalizer update
  log_s             the epoch's records: metrics.jsonl, MCAP messages, flushes
  checkpoint_s      the atomic checkpoint
  other_s           what remains of the wall clock (the budget check, the reporter)
and, measured in the same run on the same randomized models and thread count, the raw
MuJoCo limit: one `Rollout` call over one epoch's physics steps for all environments from
their current state, the drive targets held (no Python between substeps, no observation,
reward or policy). Ratios to it: `collect_to_raw_ratio` (collection samples/s over raw) and
`end_to_end_to_raw_ratio` (samples/s of the whole training loop over raw). The quick policy
check (`agile evaluate --quick`) tells whether the training that fit the budget walks.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from agile_cli.bench.machine import bench_machine
from agile_cli.control.batched import PolicyController
from agile_cli.env import core
from agile_cli.env.batched import A1Batch
from agile_cli.env.seeding import stage_seed
from agile_cli.evaluation.quick import quick_evaluate
from agile_cli.pipeline import runs
from agile_cli.rl.config import TrainConfig, resolve_config
from agile_cli.rl.runner import Trainer
from agile_cli.run.run import load_policy
from agile_cli.tracking.manifest import MetricsLog


def epoch_line(r: dict) -> str:
    return (f"epoch {r['epoch']:4d} reward {r['mean_reward']:+.3f} |vx err| {r['err_vx']:.3f} falls "
            f"{(r['fall_rate'] or 0):.0%} collect {r['time_collect']:.2f}s update {r['time_update']:.2f}s")


def bench_train(preset: str, seed: int, budget_s: float, run_dir: Path, epochs: int = 100_000,
                log=lambda line: print(line, file=sys.stderr, flush=True), overrides: list[str] = ()) -> dict:
    """Train `preset` (with `overrides`, "section.key=value") for `budget_s` seconds in a fresh
    `run_dir`; the accounting above. `log` gets one line per epoch (stderr by default: stdout
    is for the result)."""
    cfg = resolve_config(preset, overrides=list(overrides), seed=seed)
    # the lr decays over the epochs that fit the budget: estimate them from the preset's figure
    cfg = cfg.model_copy(update={"epochs": min(epochs, cfg.epochs)})
    run_dir = Path(run_dir)
    rest: list[dict] = []

    def report(record: dict) -> None:
        rest.append({"log": record["time_log"], "checkpoint": record["time_checkpoint"]})
        log(epoch_line(record))

    t0 = time.perf_counter()
    # a real run (manifest, stage marker if all epochs fit): later stages can use it. force:
    # whatever the folder held goes, but only once the run's lock is held (a second bench on
    # the same folder is refused instead of deleting the first one's files under it)
    result = runs.start_training(cfg, run_dir, force=True, time_budget_s=budget_s, reporter=report)
    wall = time.perf_counter() - t0
    if result.get("interrupted_by_user"):  # Ctrl-C: a shortened run measures nothing
        raise KeyboardInterrupt
    recs = MetricsLog.read(run_dir / "metrics.jsonl")
    raw_s = raw_epoch_seconds(cfg)
    actor, _, _ = load_policy(run_dir)
    quick = quick_evaluate(PolicyController(actor), cfg.env)
    samples = cfg.samples_per_epoch
    collect = float(np.mean([r["time_collect"] for r in recs]))
    update = float(np.mean([r["time_update"] for r in recs]))
    log_s = float(np.mean([r["log"] for r in rest]))
    checkpoint = float(np.mean([r["checkpoint"] for r in rest]))
    epoch_wall = wall / len(recs)  # includes building the env and the run's files once
    raw_sps, e2e_sps = samples / raw_s, samples / epoch_wall
    return {
        "preset": preset, "overrides": list(overrides), "seed": seed, "budget_s": budget_s, "wall_s": wall, "epochs": len(recs),
        "samples_per_epoch": samples,
        "per_epoch_s": {"collect": collect, "update": update, "log": log_s, "checkpoint": checkpoint,
                        "other": max(epoch_wall - collect - update - log_s - checkpoint, 0.0), "wall": epoch_wall},
        "raw_rollout_s": raw_s,
        "raw_samples_per_s": raw_sps,
        "collect_samples_per_s": samples / collect,
        "end_to_end_samples_per_s": e2e_sps,
        "collect_to_raw_ratio": samples / collect / raw_sps,
        "end_to_end_to_raw_ratio": e2e_sps / raw_sps,
        # kept for older readers of this JSON
        "epoch_time_s": collect + update, "collect_s": collect, "update_s": update,
        "steps_per_s": samples / (collect + update), "collect_steps_per_s": samples / collect,
        "final_reward": recs[-1]["mean_reward"], "quick": quick,
        "target_met": bool(quick["1.0"]["abs_vx_err"] is not None and quick["1.0"]["abs_vx_err"] < 0.15
                           and quick["1.0"]["fall_rate"] < 0.05),
        "threads": {"mujoco": cfg.env.threads, "torch": cfg.torch_threads},
        "machine": bench_machine(),
        "run_dir": str(run_dir),
    }


def raw_epoch_seconds(cfg: TrainConfig, repeats: int = 3) -> float:
    """The raw MuJoCo time of one epoch's physics (num_envs x steps_per_env control steps) on the
    training env's own randomized models and threads: the best of `repeats` single `Rollout` calls
    from the robots' state after a short warm-up, drive targets held."""
    sim = A1Batch(cfg.env, stage_seed(cfg.seed, "train", 0))  # the same seed: the same models as training
    for _ in range(10):  # off the spawn height, onto the feet
        sim.step(np.zeros((sim.num_envs, 12)))
    nstep = cfg.steps_per_env * sim.substeps
    controls = np.repeat(sim._ctrl[:, -1:, :], nstep, axis=1)
    out_state = np.empty((sim.num_envs, nstep, core.STATE_SIZE))
    out_sensor = np.empty((sim.num_envs, nstep, sim.model.nsensordata))
    best = float("inf")
    for _ in range(repeats):
        warm = np.zeros((sim.num_envs, sim.model.nv))
        t0 = time.perf_counter()
        sim.pool.rollout(sim.models, sim.datas, sim.state, controls, nstep=nstep, initial_warmstart=warm,
                         state=out_state, sensordata=out_sensor, skip_checks=True)
        best = min(best, time.perf_counter() - t0)
    sim.close()
    return best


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
    return {"samples": int(batch.numel()), "learning_epochs": cfg.ppo.learning_epochs, "minibatches": cfg.ppo.minibatches,
            "update_s": min(times), "torch_threads": torch.get_num_threads(), "cpus": os.cpu_count()}

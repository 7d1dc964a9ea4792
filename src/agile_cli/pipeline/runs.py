"""Run directories, written: create, resume and continue training runs (the train and
curriculum stages). Reading a run (config, policy, markers) is `agile_cli.run`'s job:
import those names from `run.run` and `run.layout`, where they are defined.
"""

from __future__ import annotations

import logging
import shutil
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import tomli_w
import torch

from agile_cli.rl.checkpoint import load_checkpoint, save_checkpoint
from agile_cli.rl.config import TrainConfig
from agile_cli.rl.curriculum import curriculum_epochs, curriculum_schedule, relative_threshold
from agile_cli.rl.runner import Reporter, Trainer
from agile_cli.run.compare import config_differences
from agile_cli.run.layout import (
    CONFIG_FILE, INCOMPLETE_FILE, INCOMPLETE_POLICY_FILE, LOCK_FILE, MANIFEST_FILE, POLICY_FILE, RunError,
)
from agile_cli.run.lock import run_lock
from agile_cli.run.run import read_run_config, resolved_dict
from agile_cli.run.stages import clear_stage, inputs_hash, mark_complete, require_complete, stage_dir, stage_status
from agile_cli.tracking.manifest import MetricsLog, RunManifest, code_version, config_hash, write_json_atomic

log = logging.getLogger(__name__)  # unconfigured, warnings reach stderr as bare lines


def default_run_name(cfg: TrainConfig) -> str:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    return f"{cfg.preset}-s{cfg.seed}-{stamp}"


def write_config_toml(path: Path, cfg: TrainConfig) -> None:
    data = _drop_none(resolved_dict(cfg))
    tmp = path.with_suffix(".toml.tmp")
    tmp.write_text(tomli_w.dumps(data))
    tmp.replace(path)


def _drop_none(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    return d


def _threads(cfg: TrainConfig) -> dict[str, int]:
    return {"torch_intra_op": torch.get_num_threads(), "torch_config": cfg.torch_threads, "mujoco": cfg.env.threads}


def train_inputs_hash(cfg: TrainConfig) -> str:
    return inputs_hash(resolved_dict(cfg), code_version())


def start_training(cfg: TrainConfig, run_dir: Path, *, force: bool = False, reporter: Reporter | None = None,
                   time_budget_s: float | None = None) -> dict:
    """The train stage of a new run (or a skip if `run_dir` already finished it identically).
    `force` starts over: everything the run directory held goes first (later stages and
    TensorBoard included). With a wall-clock budget the run stops (checkpointed,
    resumable) when it is spent."""
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise RunError(f"{run_dir}: exists and is not a directory; choose another --run-dir")
    with run_lock(run_dir, "agile train"):  # every caller (CLI, pipeline, benches, sweeps) writes alone
        return _start_training(cfg, run_dir, force=force, reporter=reporter, time_budget_s=time_budget_s)


def _start_training(cfg: TrainConfig, run_dir: Path, *, force: bool, reporter: Reporter | None,
                    time_budget_s: float | None) -> dict:
    h = train_inputs_hash(cfg)
    status = stage_status(run_dir, "train", h) if run_dir.is_dir() else "missing"
    if status == "complete" and not force:
        return {"skipped": True, "run_dir": str(run_dir)}
    if run_dir.exists() and not run_dir.is_dir():
        raise RunError(f"{run_dir}: exists and is not a directory; choose another --run-dir")
    if (run_dir / MANIFEST_FILE).exists() and not force:
        raise RunError(f"{run_dir}: a run already exists here; use --resume {run_dir} to continue it or --force to start over")
    if force and run_dir.is_dir():
        clear_run_dir(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    # The trainer (and its env) first: a config the env refuses leaves no half-made run behind.
    trainer = Trainer(cfg, run_dir, resume=False, reporter=reporter)
    manifest = RunManifest.create(run_dir.name, sys.argv, resolved_dict(cfg), cfg.seed, _threads(cfg))
    manifest.save(run_dir / MANIFEST_FILE)
    write_config_toml(run_dir / CONFIG_FILE, cfg)
    return _run_train_stage(cfg, run_dir, manifest, trainer, time_budget_s=time_budget_s)


def clear_run_dir(run_dir: Path) -> None:
    """Remove everything a run directory holds except its lock (which the caller holds)."""
    for entry in Path(run_dir).iterdir():
        if entry.name.startswith(LOCK_FILE):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def config_changes(run_dir: Path, cfg: TrainConfig) -> dict[str, list]:
    """The config keys whose value in `cfg` differs from the run's own config: {key: [run's, cfg's]}."""
    return config_differences([resolved_dict(read_run_config(run_dir)), resolved_dict(cfg)])


def continue_or_refuse(run_dir: Path, cfg: TrainConfig, *, reporter: Reporter | None = None) -> dict:
    """A new run's config given for a directory that already holds a run: the same config
    continues that run; another one is refused, naming what differs."""
    changes = config_changes(run_dir, cfg)
    if changes:
        shown = ", ".join(f"{key} {old!r} -> {new!r}" for key, (old, new) in list(changes.items())[:4])
        more = f" and {len(changes) - 4} more" if len(changes) > 4 else ""
        raise RunError(f"{run_dir}: holds a run with another config ({shown}{more}); continue it as it is with "
                       f"--resume {run_dir}, start it over with --force, or choose a new --run-dir")
    return resume_training(run_dir, reporter=reporter)


def resume_training(run_dir: Path, *, accept_changes: bool = False, reporter: Reporter | None = None) -> dict:
    """Continue a killed or interrupted run from its last checkpoint, bit-identically.
    A config file or code changed since the run started is refused unless `accept_changes`."""
    run_dir = Path(run_dir)
    with run_lock(run_dir, "agile train --resume"):
        return _resume_training(run_dir, accept_changes=accept_changes, reporter=reporter)


def _resume_training(run_dir: Path, *, accept_changes: bool, reporter: Reporter | None) -> dict:
    manifest = RunManifest.load(run_dir / MANIFEST_FILE)
    cfg = read_run_config(run_dir)
    if config_hash(resolved_dict(cfg)) != manifest.config_hash and not accept_changes:
        raise RunError(f"{run_dir}/config.toml differs from the config the run started with "
                       f"(hash {manifest.config_hash}); refusing to resume (--accept-changes resumes anyway)")
    now = code_version()
    if now != manifest.code_version and not accept_changes:
        raise RunError(f"{run_dir}: the run was started with code version {manifest.code_version}, "
                       f"this is {now}; resuming would not be exact (--accept-changes resumes anyway)")
    if stage_status(run_dir, "train", train_inputs_hash(cfg)) == "complete":
        return {"skipped": True, "run_dir": str(run_dir)}
    manifest.status = "running"
    manifest.save(run_dir / MANIFEST_FILE)
    return _run_train_stage(cfg, run_dir, manifest, Trainer(cfg, run_dir, resume=True, reporter=reporter))


def _run_train_stage(cfg: TrainConfig, run_dir: Path, manifest: RunManifest, trainer: Trainer, *,
                     time_budget_s: float | None = None) -> dict:
    if trainer.events:
        manifest.events.extend(trainer.events)
        manifest.save(run_dir / "manifest.json")
    status = "failed"
    try:
        record = trainer.train(time_budget_s=time_budget_s)
        finished = trainer.start_epoch >= cfg.epochs or record.get("epoch") == cfg.epochs - 1
        status = "finished" if finished else "interrupted"
        if finished:
            out = stage_dir(run_dir, "train")
            out.mkdir(parents=True, exist_ok=True)
            save_policy(out / POLICY_FILE, trainer, cfg)
            marker = mark_complete(run_dir, "train", train_inputs_hash(cfg), manifest.config_hash,
                                   [out / POLICY_FILE, run_dir / "metrics.jsonl"])
            manifest.stages["train"] = marker
        return {"skipped": False, "run_dir": str(run_dir), "status": status, "last": record,
                "interrupted_by_user": trainer.interrupted}
    except (KeyboardInterrupt, BrokenPipeError):
        # Ctrl-C, or the progress display's reader went away (`| head`): both come after the
        # epoch's checkpoint (the trainer reports an epoch once it is saved), so it resumes
        status = "interrupted"
        raise
    finally:
        trainer.close()
        manifest.finish(status)  # type: ignore[arg-type]
        manifest.save(run_dir / "manifest.json")


def save_policy(path: Path, trainer: Trainer, cfg: TrainConfig) -> None:
    """A stage's output: the networks, and the optimizer and learning-rate state ("ppo") that a
    later training stage continues from (see `_run_curriculum`)."""
    save_checkpoint(path, {**trainer.policy_weights(), "ppo": trainer.ppo.state_dict(), "config": resolved_dict(cfg),
                           "terrain": trainer.curriculum.terrain}, update_latest=False)


def run_curriculum(run_dir: Path, *, force: bool = False, reporter: Reporter | None = None, epochs: int | None = None) -> dict:
    """Continue a trained flat-ground policy through slopes and steps (Fig. 5C) as its own stage.

    The stage is complete when its epoch budget ran out on the last terrain. When the
    budget ran out before that (the reward threshold was never held long enough), it
    ends `incomplete`: its policy goes to `curriculum/policy-incomplete.pt`, never to
    `policy.pt`, with `curriculum/INCOMPLETE.json` and the run manifest saying which
    terrain it reached, so `load_policy` does not take it for a finished curriculum.
    Every transition is in the result, the stage's metrics and its MCAP (`/curriculum`)."""
    run_dir = Path(run_dir)
    with run_lock(run_dir, "agile curriculum"):
        return _run_curriculum(run_dir, force=force, reporter=reporter, epochs=epochs)


def _run_curriculum(run_dir: Path, *, force: bool, reporter: Reporter | None, epochs: int | None) -> dict:
    require_complete(run_dir, "train")
    cfg = read_run_config(run_dir)
    policy_file = stage_dir(run_dir, "train") / POLICY_FILE
    total = curriculum_epochs(cfg, epochs)
    stage_cfg, terrains = curriculum_schedule(cfg.model_copy(update={"epochs": total}))
    h = inputs_hash(resolved_dict(stage_cfg), policy_file, code_version(), list(terrains))
    if stage_status(run_dir, "curriculum", h) == "complete" and not force:
        return {"skipped": True, "status": "complete"}
    out = stage_dir(run_dir, "curriculum")
    resume = (out / "checkpoints" / "latest").exists() and not force
    if force and out.exists():  # redo from the flat policy: the old stage's metrics, MCAP and checkpoints go
        clear_stage(run_dir, "curriculum")
        shutil.rmtree(out)
    weights = load_checkpoint(policy_file)
    if "ppo" not in weights and not resume:
        log.warning(f"warning: {policy_file} carries no optimizer state (written by an older version): the curriculum "
                    "starts Adam afresh, whose first steps cut the learning rate to its floor for ~15 epochs")
    last = MetricsLog.read(run_dir / "metrics.jsonl")[-1]
    threshold = terrain_reward_threshold(run_dir, cfg)
    # The stage continues the train stage's optimizer (Adam's moments, the learning rate): a fresh
    # Adam on a trained policy takes full-size sign steps, the KL-adaptive rule answers by cutting
    # the rate to its floor, and the first ~15 epochs on slopes learned at 1e-6 (measured, seed 4).
    trainer = Trainer(stage_cfg, out, terrains=terrains, init_weights=weights, init_optimizer=weights.get("ppo"),
                      resume=resume, stage="curriculum",
                      reporter=reporter,
                      terrain_reward_threshold=threshold, initial_command_scale=last.get("command_scale"))
    try:
        record = trainer.train()
        budget_spent = record.get("epoch") == total - 1 or trainer.start_epoch >= total
        reached = trainer.curriculum.terrain
        transitions = [{"epoch": r["epoch"], "from": r["terrain"], "to": r["curriculum_transition"]}
                       for r in MetricsLog.read(out / "metrics.jsonl") if r.get("curriculum_transition")]
        summary = {"terrains": list(terrains), "terrain_reached": reached, "transitions": transitions,
                   "epochs": total, "reward_threshold": threshold}
        if stage_cfg.env.terrain_levels is not None:  # mean level per terrain, 1 = all on the paper's
            summary["levels_reached"] = trainer.env.terrain_levels()
        if not budget_spent:
            status = "interrupted"
        elif reached == terrains[-1]:
            status = "complete"
            (out / INCOMPLETE_FILE).unlink(missing_ok=True)
            save_policy(out / POLICY_FILE, trainer, stage_cfg)
            mark_complete(run_dir, "curriculum", h, config_hash(resolved_dict(stage_cfg)), [out / POLICY_FILE, out / "metrics.jsonl"])
        else:
            status = "incomplete"
            save_policy(out / INCOMPLETE_POLICY_FILE, trainer, stage_cfg)
            write_json_atomic(out / INCOMPLETE_FILE, {"status": status, **summary})
        _record_stage_in_manifest(run_dir, "curriculum", {"status": status, **summary})
        return {"skipped": False, "status": status, **summary, "last": record}
    finally:
        trainer.close()


def _record_stage_in_manifest(run_dir: Path, stage: str, entry: dict) -> None:
    path = Path(run_dir) / "manifest.json"
    manifest = RunManifest.load(path)
    manifest.stages[stage] = entry
    manifest.save(path)


def terrain_reward_threshold(run_dir: Path, cfg: TrainConfig) -> float:
    """The reward per step the curriculum asks for on each terrain (see CurriculumConfig)."""
    if cfg.curriculum.reward_threshold is not None:
        return cfg.curriculum.reward_threshold
    rewards = [r["mean_reward"] for r in MetricsLog.read(Path(run_dir) / "metrics.jsonl")]
    if not rewards:
        raise RunError(f"{run_dir}/metrics.jsonl: no training epochs to derive the curriculum threshold from")
    return relative_threshold(cfg.curriculum, rewards)

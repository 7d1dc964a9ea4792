"""The on-policy training loop: collect with TorchRL's `Collector`, update with PPO, log, checkpoint.

One epoch, top to bottom:
  1. collect `steps_per_env` steps in every environment (Collector over `AgileEnv`)
  2. PPO update on the batch (`rl.ppo`), then update the observation normalizer
  3. terrain curriculum (`rl.curriculum`): move to the next terrain once the reward has
     stayed above the threshold for the patience window, in a new env with its own random
     streams (`env.seeding.stage_seed`: run seed, stage, terrain index)
  4. record (`rl.training_log`): metrics.jsonl line, MCAP messages (episodes, epoch,
     curriculum), TensorBoard scalars, flushed to disk
  5. checkpoint (atomic) with weights, optimizer, schedules, normalizer, env state and
     every RNG state, so `--resume` continues bit-identically
The loop stops after `cfg.epochs` epochs, or cleanly after the current checkpoint on Ctrl-C
or SIGTERM (`interrupts.stop_requests`).
"""

from __future__ import annotations

import logging
import random
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.collectors import Collector

from agile_cli.env.mirror import a1_symmetry
from agile_cli.env.seeding import stage_seed
from agile_cli.env.observation import ACTION_SIZE
from agile_cli.env.torchrl_env import AgileEnv
from agile_cli.interrupts import stop_requests
from agile_cli.rl.actor_critic import build_actor_critic
from agile_cli.rl.checkpoint import (
    CheckpointError, checkpoint_path, find_resume_checkpoint, load_checkpoint, prune_checkpoints, restore_rng_state,
    rng_state_dict, save_checkpoint,
)
from agile_cli.rl.config import TrainConfig, cpu_supports_bf16
from agile_cli.rl.curriculum import CurriculumState, entry_env
from agile_cli.rl.ppo import PPO
from agile_cli.rl.training_log import TrainingLog, epoch_record
from agile_cli.tracking.manifest import MetricsLog, cpu_model

Reporter = Callable[[dict[str, Any]], None]
log = logging.getLogger(__name__)  # unconfigured, warnings reach stderr as bare lines
REPEAT_STOP_S = 1.0  # a stop signal this soon after the first is the same request delivered twice


def to_checkpointable(obj: Any) -> Any:
    """numpy arrays -> tensors, recursively (checkpoints load with weights_only=True)."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(obj.copy())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: to_checkpointable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_checkpointable(v) for v in obj]
    return obj


def from_checkpointable(obj: Any) -> Any:
    if isinstance(obj, torch.Tensor):
        return obj.numpy()
    if isinstance(obj, dict):
        return {k: from_checkpointable(v) for k, v in obj.items()}
    return obj


def seed_everything(seed: int, torch_threads: int) -> None:
    torch.set_num_threads(torch_threads)
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


class Trainer:
    """Trains (or continues) one policy in `out_dir`; see the module docstring.

    `stage` names the training stage ("train", "curriculum"; `choices.TRAINING_STAGES`): the env
    of terrain i is seeded from (cfg.seed, stage, i), so no stage or terrain replays another's
    resets, commands and randomization draws; ("train", 0) is cfg.seed itself.
    `init_weights` / `init_optimizer` start it from an earlier stage's networks and PPO
    state (a stage's policy.pt holds both); `resume` continues this stage's own checkpoint."""

    def __init__(
        self,
        cfg: TrainConfig,
        out_dir: Path,
        *,
        terrains: tuple[str, ...] | None = None,
        init_weights: dict | None = None,
        init_optimizer: dict | None = None,
        resume: bool = False,
        stage: str = "train",
        reporter: Reporter | None = None,
        terrain_reward_threshold: float | None = None,
        initial_command_scale: float | None = None,
    ):
        self.cfg = cfg
        self.stage = stage
        stage_seed(cfg.seed, stage, 0)  # an unknown stage fails here, before any work
        self.out_dir = Path(out_dir)
        self.ckpt_dir = self.out_dir / "checkpoints"
        self.reporter = reporter or (lambda record: None)
        seed_everything(cfg.seed, cfg.torch_threads)
        if cfg.network.bf16 is True and not cpu_supports_bf16():
            # a config resolved on an AMX/AVX-512-bf16 CPU (a run resumed or a file copied from one):
            # oneDNN emulates bf16 here: a 6144 x 512 -> 256 layer took 86 ms against 11 ms in float32
            # (2-core AMD EPYC, 2026-12-18)
            log.warning(f"warning: network.bf16 = true on a CPU without bf16 matmuls ({cpu_model()}): its matmuls "
                        "run emulated, ~8x slower than float32 here; network.bf16 = \"auto\" chooses per CPU")
        self.curriculum = CurriculumState.for_training(cfg, terrains, terrain_reward_threshold)
        self.actor, self.critic, self.actor_net, self.critic_net = build_actor_critic(
            cfg.env.obs_layout.size, ACTION_SIZE, cfg.network.hidden, cfg.ppo.init_noise_std, cfg.network.bf16 is True
        )
        if init_weights is not None:
            self.actor_net.load_state_dict(init_weights["actor"])
            self.critic_net.load_state_dict(init_weights["critic"])
        self.ppo = PPO(cfg, self.actor, self.critic, self.actor_net, symmetry=a1_symmetry(cfg.env.obs_layout))
        if init_optimizer is not None and not resume:  # continue an earlier stage's optimizer
            self.ppo.load_state_dict(init_optimizer)
        self.start_epoch = 0
        self.events: list[dict[str, Any]] = []  # what happened on the way in (checkpoint fallbacks), for the logs
        self.diverged_total = 0  # simulations reset after a blow-up, over the whole run
        sim_state, env_seed = None, None
        if resume:
            sim_state, env_seed = self._load_latest()
        # on resume the curriculum index is the checkpoint's and the env is rebuilt with the
        # seed it had: its randomized models are not in the state, they come from the seed
        self.env = self._make_env(self.curriculum.index, sim_state, env_seed)
        if initial_command_scale is not None and sim_state is None:
            self.env.command_scale = initial_command_scale  # continue where the previous stage got to
        self.collector = self._make_collector()
        self._stop_requested = False
        self._stop_requested_at = 0.0
        self.interrupted = False  # stopped by Ctrl-C or SIGTERM (not by the epoch count or a time budget)

    # ------------------------------------------------------------------ construction
    def _make_env(self, index: int, sim_state: dict | None = None, seed: int | None = None) -> AgileEnv:
        """The env of terrain `index` of the schedule, seeded for (run seed, stage, index)
        unless `seed` (a resumed checkpoint's) is given."""
        env_cfg = self.cfg.env  # with terrain levels the env mixes its grounds itself
        if env_cfg.terrain_levels is None:
            env_cfg = entry_env(env_cfg, self.curriculum.terrains[index])
        self.env_seed = stage_seed(self.cfg.seed, self.stage, index) if seed is None else int(seed)
        env = AgileEnv(env_cfg, seed=self.env_seed)
        if sim_state is not None:
            env.restore(sim_state)
        return env

    def _make_collector(self) -> Collector:
        return Collector(
            self.env, self.actor, frames_per_batch=self.cfg.samples_per_epoch, total_frames=-1,
            trust_policy=True, auto_register_policy_transforms=False,
        )

    def _load_latest(self) -> tuple[dict, int]:
        """Restore everything from the newest intact checkpoint; returns the env's state and seed."""
        point = find_resume_checkpoint(self.ckpt_dir)  # CheckpointError if every file is damaged
        if point is None:
            raise CheckpointError(f"{self.ckpt_dir}: no checkpoint to resume from")
        path = point.path
        if point.damaged:  # one line, and an event for the manifest and the MCAP
            names = ", ".join(p.name for p, _ in point.damaged)
            log.warning(f"warning: damaged checkpoint {names} in {self.ckpt_dir}; resuming from {path.name}")
            self.events.append({"kind": "checkpoint_fallback", "damaged": [str(p) for p, _ in point.damaged],
                                "reasons": [why for _, why in point.damaged], "used": str(path)})
        ckpt = load_checkpoint(path)
        stage = ckpt.get("stage", self.stage)  # checkpoints before per-stage seeds carry none
        if stage != self.stage:
            raise CheckpointError(f"{path}: written by the {stage!r} stage, not {self.stage!r}; "
                                  "resume it as that stage")
        self.actor_net.load_state_dict(ckpt["actor"])
        self.critic_net.load_state_dict(ckpt["critic"])
        self.ppo.load_state_dict(ckpt["ppo"])
        self.curriculum.load_state_dict(ckpt["curriculum"])
        restore_rng_state(ckpt["rng"])
        self.start_epoch = int(ckpt["epoch"]) + 1
        self.diverged_total = int(ckpt["diverged_total"])
        MetricsLog.truncate_after(self.out_dir / "metrics.jsonl", int(ckpt["epoch"]))
        # before per-stage seeds every env was built with the run seed: resume those exactly too
        env_seed = int(ckpt.get("env_seed", self.cfg.seed))
        return from_checkpointable(ckpt["env"]), env_seed

    def _checkpoint(self, epoch: int) -> Path:
        payload = {
            "epoch": epoch,
            "actor": self.actor_net.state_dict(),
            "critic": self.critic_net.state_dict(),
            "ppo": self.ppo.state_dict(),
            "curriculum": self.curriculum.state_dict(),
            "terrain": self.curriculum.terrain,
            "stage": self.stage,
            "env_seed": self.env_seed,
            "env": to_checkpointable(self.env.state_dict()),
            "diverged_total": self.diverged_total,
            "rng": rng_state_dict(),
            "config": self.cfg.model_dump(mode="json"),
        }
        path = checkpoint_path(self.ckpt_dir, epoch)
        save_checkpoint(path, payload)
        prune_checkpoints(self.ckpt_dir, self.cfg.log.keep_checkpoints)
        return path

    # ------------------------------------------------------------------ loop
    def _stop_signals_stop(self) -> AbstractContextManager[None]:
        """While inside: Ctrl-C (SIGINT) or SIGTERM stops the loop after the current epoch's
        checkpoint. A process started with SIGINT ignored (a shell's background job) keeps
        ignoring it; SIGTERM still stops it."""
        return stop_requests(self._request_stop)

    def _request_stop(self, signum: int) -> None:
        now = time.monotonic()
        if self._stop_requested:
            # `timeout`, Slurm and a sweep passing its SIGTERM on can deliver one stop twice
            # within milliseconds: that is still the first request. A later one: stop now
            # (checkpoints are atomic, the last one stands).
            if now - self._stop_requested_at >= REPEAT_STOP_S:
                raise KeyboardInterrupt
            return
        self._stop_requested, self._stop_requested_at = True, now
        self.interrupted = True

    def train(self, time_budget_s: float | None = None) -> dict[str, Any]:
        """Run the remaining epochs (or until `time_budget_s` of wall-clock has passed, then
        checkpoint and stop); returns the last epoch's record (or {} if none ran)."""
        cfg = self.cfg
        started = time.perf_counter()
        record: dict[str, Any] = {}
        with TrainingLog(self.out_dir, cfg, self.start_epoch) as logs, self._stop_signals_stop():
            if self.start_epoch > 0:
                logs.event({"kind": "resume"}, self.start_epoch)
            for event in self.events:
                logs.event(event, self.start_epoch)
            iterator = iter(self.collector)
            epoch = self.start_epoch
            while epoch < cfg.epochs and not self._stop_requested:
                t0 = time.perf_counter()
                batch = next(iterator)
                t1 = time.perf_counter()
                stats = self.ppo.update(batch, epoch)
                self.actor_net.normalizer.update(batch.get("observation"))
                t2 = time.perf_counter()
                record, episodes = epoch_record(
                    epoch, batch, stats, terrain=self.curriculum.terrain, samples=cfg.samples_per_epoch,
                    noise_std=float(self.actor_net.log_std.detach().exp().mean()),
                    diverged_before=self.diverged_total, t_collect=t1 - t0, t_update=t2 - t1)
                self.diverged_total = record["diverged_total"]
                record["command_scale"] = self.env.command_scale
                record.update({f"level_{name}": v for name, v in self.env.terrain_levels().items()})
                self.env.update_command_curriculum(record["term_lin_vel"])
                next_terrain = self.curriculum.observe(record["mean_reward"])
                if next_terrain is not None:
                    record["curriculum_transition"] = next_terrain
                    logs.curriculum_transition(epoch, record["terrain"], next_terrain, self.curriculum.reason)
                logs.epoch(record, episodes)
                if next_terrain is not None:
                    self._switch_terrain()
                    iterator = iter(self.collector)
                logs.flush()
                t3 = time.perf_counter()
                if time_budget_s is not None and t3 - started >= time_budget_s:
                    self._stop_requested = True
                if (epoch + 1) % cfg.log.checkpoint_every == 0 or epoch + 1 == cfg.epochs or self._stop_requested:
                    self._checkpoint(epoch)
                # the rest of the epoch, for the reporter (benchmarks): records and logs, checkpoint
                record = {**record, "time_log": t3 - t2, "time_checkpoint": time.perf_counter() - t3}
                self.reporter(record)
                epoch += 1
        return record

    def _switch_terrain(self) -> None:
        """Move to the curriculum's current terrain (`observe` has advanced the index)."""
        scale = self.env.command_scale  # the command curriculum carries over to the new ground
        self.collector.shutdown()
        self.env.close()
        self.env = self._make_env(self.curriculum.index)
        self.env.command_scale = scale
        self.collector = self._make_collector()

    def policy_weights(self) -> dict:
        return {"actor": self.actor_net.state_dict(), "critic": self.critic_net.state_dict()}

    def close(self) -> None:
        self.collector.shutdown()
        self.env.close()

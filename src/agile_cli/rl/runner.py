"""The on-policy training loop: collect with TorchRL's `Collector`, update with PPO, log, checkpoint.

One epoch, top to bottom:
  1. collect `steps_per_env` steps in every environment (Collector over `AgileEnv`)
  2. PPO update on the batch (`rl.ppo`), then update the observation normalizer
  3. record: metrics.jsonl line, MCAP messages (episodes and epoch), flushed to disk
  4. checkpoint (atomic) with weights, optimizer, schedules, normalizer, env state and
     every RNG state, so `--resume` continues bit-identically
  5. terrain curriculum: move to the next terrain once the reward has stayed above the
     threshold for the patience window, in a new env with its own random streams
     (`env.seeding.stage_seed`: run seed, stage, terrain index)
The loop stops after `cfg.epochs` epochs, or cleanly after the current checkpoint on Ctrl-C.
"""

from __future__ import annotations

import logging
import random
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.collectors import Collector

from agile_cli.env.batched import FinishedEpisodes
from agile_cli.env.core import REWARD_TERMS, SIDE_NAMES
from agile_cli.env.mirror import A1_SYMMETRY
from agile_cli.env.seeding import stage_seed
from agile_cli.env.observation import ACTION_SIZE, OBS_SIZE
from agile_cli.env.torchrl_env import AgileEnv, finished_episodes, step_statistics
from agile_cli.rl.actor_critic import build_actor_critic
from agile_cli.rl.checkpoint import (
    CheckpointError, checkpoint_path, find_resume_checkpoint, load_checkpoint, prune_checkpoints, restore_rng_state,
    rng_state_dict, save_checkpoint,
)
from agile_cli.rl.config import TrainConfig
from agile_cli.rl.ppo import PPO
from agile_cli.tracking.manifest import MetricsLog
from agile_cli.tracking.mcap_log import ROLLOUT_LOG_NAME, McapLogWriter, next_segment_path
from agile_cli.tracking.tensorboard import TensorBoardLog

Reporter = Callable[[dict[str, Any]], None]
log = logging.getLogger(__name__)  # unconfigured, warnings reach stderr as bare lines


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


class CurriculumState:
    """Fig. 5C schedule: index into the terrain list and the run of good epochs."""

    def __init__(self, terrains: tuple[str, ...], threshold: float, patience: int):
        self.terrains, self.threshold, self.patience = terrains, threshold, patience
        self.index, self.streak = 0, 0

    @property
    def terrain(self) -> str:
        return self.terrains[self.index]

    def observe(self, mean_reward: float) -> str | None:
        """Feed one epoch's reward; returns the next terrain when it is time to move on."""
        self.streak = self.streak + 1 if mean_reward >= self.threshold else 0
        if self.streak >= self.patience and self.index + 1 < len(self.terrains):
            self.index += 1
            self.streak = 0
            return self.terrain
        return None

    def state_dict(self) -> dict:
        return {"index": self.index, "streak": self.streak}

    def load_state_dict(self, d: dict) -> None:
        self.index, self.streak = int(d["index"]), int(d["streak"])


class Trainer:
    """Trains (or continues) one policy in `out_dir`; see the module docstring.

    `stage` names the training stage ("train", "curriculum"; `env.seeding.STAGES`): the env
    of terrain i is seeded from (cfg.seed, stage, i), so no stage or terrain replays another's
    resets, commands and randomization draws; ("train", 0) is cfg.seed itself."""

    def __init__(
        self,
        cfg: TrainConfig,
        out_dir: Path,
        *,
        terrains: tuple[str, ...] | None = None,
        init_weights: dict | None = None,
        resume: bool = False,
        stage: str = "train",
        reporter: Reporter | None = None,
        curriculum_threshold: float | None = None,
        initial_command_scale: float | None = None,
    ):
        self.cfg = cfg
        self.stage = stage
        stage_seed(cfg.seed, stage, 0)  # an unknown stage fails here, before any work
        self.out_dir = Path(out_dir)
        self.ckpt_dir = self.out_dir / "checkpoints"
        self.reporter = reporter or (lambda record: None)
        seed_everything(cfg.seed, cfg.torch_threads)
        schedule = terrains or (cfg.env.terrain,)
        threshold = curriculum_threshold if curriculum_threshold is not None else cfg.curriculum.reward_threshold
        self.curriculum = CurriculumState(schedule, float("inf") if threshold is None else threshold,
                                          cfg.curriculum.patience_epochs)
        self.actor, self.critic, self.actor_net, self.critic_net = build_actor_critic(
            OBS_SIZE, ACTION_SIZE, cfg.network.hidden, cfg.ppo.init_noise_std, cfg.network.bf16 is True
        )
        if init_weights is not None:
            self.actor_net.load_state_dict(init_weights["actor"])
            self.critic_net.load_state_dict(init_weights["critic"])
        self.ppo = PPO(cfg, self.actor, self.critic, self.actor_net, symmetry=A1_SYMMETRY)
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

    # ------------------------------------------------------------------ construction
    def _make_env(self, index: int, sim_state: dict | None = None, seed: int | None = None) -> AgileEnv:
        """The env of terrain `index` of the schedule, seeded for (run seed, stage, index)
        unless `seed` (a resumed checkpoint's) is given."""
        env_cfg = self.cfg.env.model_copy(update={"terrain": self.curriculum.terrains[index]})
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
    def _request_stop(self, signum, frame) -> None:
        if self._stop_requested:  # second Ctrl-C: stop now (checkpoints are atomic)
            raise KeyboardInterrupt
        self._stop_requested = True

    def train(self, time_budget_s: float | None = None) -> dict[str, Any]:
        """Run the remaining epochs (or until `time_budget_s` of wall-clock has passed, then
        checkpoint and stop); returns the last epoch's record (or {} if none ran)."""
        cfg = self.cfg
        started = time.perf_counter()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        metrics = MetricsLog(self.out_dir / "metrics.jsonl")
        mcap = McapLogWriter(next_segment_path(self.out_dir / ROLLOUT_LOG_NAME), chunk_size=cfg.log.mcap_chunk_bytes)
        tensorboard = TensorBoardLog(self.out_dir, cfg.samples_per_epoch, self.start_epoch) if cfg.log.tensorboard else None
        previous_handler = signal.signal(signal.SIGINT, self._request_stop)
        record: dict[str, Any] = {}
        try:
            if self.start_epoch > 0:
                mcap.write("/event", {"kind": "resume", "epoch": self.start_epoch})
            for event in self.events:
                mcap.write("/event", {**event, "epoch": self.start_epoch})
            iterator = iter(self.collector)
            epoch = self.start_epoch
            while epoch < cfg.epochs and not self._stop_requested:
                t0 = time.perf_counter()
                batch = next(iterator)
                t1 = time.perf_counter()
                stats = self.ppo.update(batch, epoch)
                self.actor_net.normalizer.update(batch.get("observation"))
                t2 = time.perf_counter()
                record, episodes = self._record(epoch, batch, stats, t1 - t0, t2 - t1)
                record["command_scale"] = self.env.command_scale
                self.env.update_command_curriculum(record["term_lin_vel"])
                next_terrain = self.curriculum.observe(record["mean_reward"])
                if next_terrain is not None:
                    record["curriculum_transition"] = next_terrain
                    mcap.write("/curriculum", {"epoch": epoch, "from_terrain": record["terrain"], "to_terrain": next_terrain,
                                               "reason": f"reward >= {self.curriculum.threshold:.4g} for {cfg.curriculum.patience_epochs} epochs"})
                self._log_mcap(mcap, epoch, record, episodes)
                metrics.append(record)
                if tensorboard is not None:
                    tensorboard.write(record)
                if next_terrain is not None:
                    self._switch_terrain()
                    iterator = iter(self.collector)
                mcap.flush()
                if time_budget_s is not None and time.perf_counter() - started >= time_budget_s:
                    self._stop_requested = True
                if (epoch + 1) % cfg.log.checkpoint_every == 0 or epoch + 1 == cfg.epochs or self._stop_requested:
                    self._checkpoint(epoch)
                self.reporter(record)
                epoch += 1
        finally:
            signal.signal(signal.SIGINT, previous_handler)
            mcap.close()
            if tensorboard is not None:
                tensorboard.close()
        return record

    def _switch_terrain(self) -> None:
        """Move to the curriculum's current terrain (`observe` has advanced the index)."""
        scale = self.env.command_scale  # the command curriculum carries over to the new ground
        self.collector.shutdown()
        self.env.close()
        self.env = self._make_env(self.curriculum.index)
        self.env.command_scale = scale
        self.collector = self._make_collector()

    def _record(self, epoch: int, batch, stats, t_collect: float, t_update: float) -> tuple[dict[str, Any], FinishedEpisodes]:
        """The epoch's metrics record, and the episodes that finished during it, from the
        collected batch alone (the env returns each step's statistics with the step)."""
        episodes = finished_episodes(batch)
        step_stats = step_statistics(batch)
        self.diverged_total += step_stats.pop("diverged")
        sides = {side: step_stats.pop(f"samples_{side}") for side in ("left", "right", "none")}
        falls = {name: int((episodes.fell & (episodes.side == code)).sum()) for code, name in SIDE_NAMES.items()}
        n = self.cfg.samples_per_epoch
        return {
            "epoch": epoch,
            "terrain": self.curriculum.terrain,
            "samples": n,
            "mean_reward": float(batch.get(("next", "reward")).mean()),
            "episodes": int(len(episodes.env)),
            "mean_episode_return": float(episodes.ret.mean()) if len(episodes.env) else None,
            "mean_episode_length": float(episodes.length.mean()) if len(episodes.env) else None,
            "falls": int(episodes.fell.sum()),
            "fall_rate": float(episodes.fell.mean()) if len(episodes.env) else None,
            "samples_left": sides["left"], "samples_right": sides["right"], "samples_none": sides["none"],
            "left_right_ratio": sides["left"] / sides["right"] if sides["right"] else None,
            "falls_left": falls["left"], "falls_right": falls["right"], "falls_none": falls["none"],
            **step_stats,
            "lr": stats.lr, "kl": stats.kl, "loss_policy": stats.loss_policy, "loss_value": stats.loss_value,
            "entropy": stats.entropy, "clip_fraction": stats.clip_fraction, "symmetry_loss": stats.symmetry_loss,
            "noise_std": float(self.actor_net.log_std.detach().exp().mean()),
            "time_collect": t_collect, "time_update": t_update,
            "steps_per_s": n / max(t_collect + t_update, 1e-9),
            "collect_steps_per_s": n / max(t_collect, 1e-9),
            "diverged_total": self.diverged_total,
        }, episodes

    def _log_mcap(self, mcap: McapLogWriter, epoch: int, record: dict[str, Any], e: FinishedEpisodes) -> None:
        for i in range(len(e.env)):  # one message per finished episode (logging, not the step path)
            mcap.write("/episode", {
                "epoch": epoch, "env": int(e.env[i]),
                "command": {"vx": float(e.command[i, 0]), "vy": float(e.command[i, 1]), "wz": float(e.command[i, 2])},
                "side": SIDE_NAMES[int(e.side[i])], "length": int(e.length[i]), "fell": bool(e.fell[i]),
                "timed_out": bool(e.timed_out[i]), "return": float(e.ret[i]),
                "reward_terms": {k: float(e.terms[k][i]) for k in REWARD_TERMS}, "terrain": record["terrain"],
            })
        mcap.write("/epoch", {
            **{k: record[k] for k in ("epoch", "samples_left", "samples_right", "samples_none", "left_right_ratio",
                                      "falls_left", "falls_right", "falls_none", "episodes", "mean_reward", "lr", "kl",
                                      "loss_policy", "loss_value", "entropy", "clip_fraction", "steps_per_s", "terrain")},
            "reward_terms": {k: record[f"term_{k}"] for k in REWARD_TERMS},
        })

    def policy_weights(self) -> dict:
        return {"actor": self.actor_net.state_dict(), "critic": self.critic_net.state_dict()}

    def close(self) -> None:
        self.collector.shutdown()
        self.env.close()

"""What a training run records, per `Trainer.train()` call: metrics.jsonl, the MCAP rollout
log and (with `log.tensorboard`) TensorBoard scalars.

`epoch_record` turns one epoch's collected batch and PPO statistics into the metrics record;
`TrainingLog` opens the three writers once and writes each epoch to all of them:
  metrics.jsonl   one line per epoch (`tracking.manifest.MetricsLog`), fsynced on append
  rollouts.mcap   `/episode` per finished episode, `/epoch`, `/curriculum` and `/event`
                  messages (`tracking.mcap_log`); a resumed run writes the next segment
  tb/             the record's numeric values (`tracking.tensorboard`)
`flush()` once per epoch puts the MCAP messages on disk; `close()` (or leaving the `with`
block) closes every writer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from agile_cli.env.core import REWARD_TERMS, SIDE_NAMES
from agile_cli.env.torchrl_env import FinishedEpisodes, finished_episodes, step_statistics
from agile_cli.rl.config import TrainConfig
from agile_cli.tracking.manifest import MetricsLog
from agile_cli.tracking.mcap_log import ROLLOUT_LOG_NAME, McapLogWriter, next_segment_path
from agile_cli.tracking.tensorboard import TensorBoardLog

# the metrics record's keys that go into each `/epoch` message
EPOCH_MESSAGE_KEYS = ("epoch", "samples_left", "samples_right", "samples_none", "left_right_ratio",
                      "falls_left", "falls_right", "falls_none", "episodes", "mean_reward", "lr", "kl",
                      "loss_policy", "loss_value", "entropy", "clip_fraction", "steps_per_s", "terrain")


def epoch_record(epoch: int, batch, stats, *, terrain: str, samples: int, noise_std: float, diverged_before: int,
                 t_collect: float, t_update: float) -> tuple[dict[str, Any], FinishedEpisodes]:
    """The epoch's metrics record, and the episodes that finished during it, from the
    collected batch alone (the env returns each step's statistics with the step).
    `diverged_before` is the run's count of diverged simulations before this epoch; the
    record's `diverged_total` adds this epoch's."""
    episodes = finished_episodes(batch)
    step_stats = step_statistics(batch)
    diverged_total = diverged_before + step_stats.pop("diverged")
    sides = {side: step_stats.pop(f"samples_{side}") for side in ("left", "right", "none")}
    falls = {name: int((episodes.fell & (episodes.side == code)).sum()) for code, name in SIDE_NAMES.items()}
    return {
        "epoch": epoch,
        "terrain": terrain,
        "samples": samples,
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
        "noise_std": noise_std,
        "time_collect": t_collect, "time_update": t_update,
        "steps_per_s": samples / max(t_collect + t_update, 1e-9),
        "collect_steps_per_s": samples / max(t_collect, 1e-9),
        "diverged_total": diverged_total,
    }, episodes


class TrainingLog:
    """The metrics, MCAP and TensorBoard writers of one `train()` call in `out_dir`, which
    starts at `start_epoch` (> 0 on resume: TensorBoard drops its later steps)."""

    def __init__(self, out_dir: Path, cfg: TrainConfig, start_epoch: int = 0):
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        self.metrics = MetricsLog(out_dir / "metrics.jsonl")
        self.mcap = McapLogWriter(next_segment_path(out_dir / ROLLOUT_LOG_NAME), chunk_size=cfg.log.mcap_chunk_bytes)
        try:
            self.tensorboard = TensorBoardLog(out_dir, cfg.samples_per_epoch, start_epoch) if cfg.log.tensorboard else None
        except BaseException:
            self.mcap.close()
            raise

    def __enter__(self) -> TrainingLog:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def event(self, event: dict[str, Any], epoch: int) -> None:
        """An `/event` message (resume, checkpoint fallback, ...), stamped with `epoch`."""
        self.mcap.write("/event", {**event, "epoch": epoch})

    def curriculum_transition(self, epoch: int, from_terrain: str, to_terrain: str, reason: str) -> None:
        self.mcap.write("/curriculum", {"epoch": epoch, "from_terrain": from_terrain, "to_terrain": to_terrain,
                                        "reason": reason})

    def epoch(self, record: dict[str, Any], episodes: FinishedEpisodes) -> None:
        """The epoch's episodes and summary to the MCAP, its record to metrics.jsonl and TensorBoard."""
        self._log_mcap(record, episodes)
        self.metrics.append(record)
        if self.tensorboard is not None:
            self.tensorboard.write(record)

    def flush(self) -> None:
        """Everything written so far survives a kill (metrics and TensorBoard flush on write)."""
        self.mcap.flush()

    def close(self) -> None:
        try:
            self.mcap.close()
        finally:
            if self.tensorboard is not None:
                self.tensorboard.close()

    def _log_mcap(self, record: dict[str, Any], e: FinishedEpisodes) -> None:
        epoch = record["epoch"]
        for i in range(len(e.env)):  # one message per finished episode (logging, not the step path)
            self.mcap.write("/episode", {
                "epoch": epoch, "env": int(e.env[i]),
                "command": {"vx": float(e.command[i, 0]), "vy": float(e.command[i, 1]), "wz": float(e.command[i, 2])},
                "side": SIDE_NAMES[int(e.side[i])], "length": int(e.length[i]), "fell": bool(e.fell[i]),
                "timed_out": bool(e.timed_out[i]), "return": float(e.ret[i]),
                "reward_terms": {k: float(e.terms[k][i]) for k in REWARD_TERMS}, "terrain": record["terrain"],
            })
        self.mcap.write("/epoch", {
            **{k: record[k] for k in EPOCH_MESSAGE_KEYS},
            "reward_terms": {k: record[f"term_{k}"] for k in REWARD_TERMS},
        })

"""TensorBoard scalars of every epoch record (optional: `pip install agile-cli[tensorboard]`).

Switched on with `log.tensorboard = true`; the event files go to `<run or stage dir>/tb/`.
Keys are namespaced as CleanRL does, so TensorBoard groups them into sections:
  train/     reward, episode return and length, learning rate, noise, speed, command scale
  losses/    policy, value, entropy, KL, clip fraction, symmetry loss
  env/       tracking errors, falls, pushes, reward terms, divergences
  symmetry/  left/right/none samples, the L/R ratio, falls by side
The x axis is the number of environment steps so far (CleanRL's global_step), so runs
with different batch sizes line up. A resumed run purges the steps after its checkpoint.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

LOSSES = {"loss_policy", "loss_value", "entropy", "kl", "clip_fraction", "symmetry_loss"}
SYMMETRY = {"samples_left", "samples_right", "samples_none", "left_right_ratio", "falls_left", "falls_right", "falls_none"}
TRAIN = {"mean_reward", "mean_episode_return", "mean_episode_length", "lr", "noise_std", "steps_per_s",
         "collect_steps_per_s", "time_collect", "time_update", "command_scale"}
NOT_SCALARS = {"epoch", "samples", "terrain", "curriculum_transition"}


def scalar_name(key: str) -> str:
    """The namespaced TensorBoard tag of a metrics.jsonl key."""
    if key in LOSSES:
        return f"losses/{key}"
    if key in SYMMETRY:
        return f"symmetry/{key}"
    if key in TRAIN:
        return f"train/{key}"
    if key.startswith("level_"):  # terrain levels: each terrain's mean level
        return f"curriculum/{key}"
    return f"env/{key}"  # err_*, fall_rate, falls, episodes, pushes, term_*, diverged_total


def scalars(record: dict[str, Any]) -> dict[str, float]:
    """The record's numeric values under their tags (None and text are left out)."""
    return {scalar_name(k): float(v) for k, v in record.items()
            if k not in NOT_SCALARS and isinstance(v, (int, float)) and not isinstance(v, bool)}


class TensorBoardLog:
    """Writes each epoch record as scalars; a no-op (after one warning) without tensorboard."""

    def __init__(self, out_dir: Path, samples_per_epoch: int, start_epoch: int = 0):
        self.samples_per_epoch = samples_per_epoch
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            log.warning("warning: log.tensorboard is on but tensorboard is not installed "
                        "(pip install 'agile-cli[tensorboard]'); no TensorBoard scalars are written")
            self.writer = None
            return
        purge = self.global_step(start_epoch) if start_epoch > 0 else None
        self.writer = SummaryWriter(log_dir=str(Path(out_dir) / "tb"), purge_step=purge)

    def global_step(self, epoch: int) -> int:
        """Environment steps collected before `epoch`'s update."""
        return (epoch + 1) * self.samples_per_epoch

    def write(self, record: dict[str, Any]) -> None:
        if self.writer is None:
            return
        step = self.global_step(int(record["epoch"]))
        for tag, value in scalars(record).items():
            self.writer.add_scalar(tag, value, step)
        self.writer.flush()  # survives a kill, like metrics.jsonl

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()

"""The terrain curriculum (Fig. 5C): which terrains, for how many epochs, and when to move on.

The curriculum stage continues the flat-ground policy over `cfg.curriculum.terrains` without
"flat" (it was the train stage's ground), moving to the next terrain once the mean reward per
step has stayed at or above a threshold for `patience_epochs` consecutive epochs, and not before
`min_epochs_per_terrain` epochs on it (`CurriculumState`). The threshold is `reward_threshold` if set, else `relative_threshold` x
the mean reward of the train stage's last `THRESHOLD_EPOCHS` epochs (`relative_threshold`).
The stage's budget is `epochs_per_terrain` per terrain unless given (`curriculum_epochs`).
An entry may be a mix, "slopes+steps+cobbles": those terrains in one batch (`entry_env`), one
entry to the budget and the floor.
With `mode = "levels"` the stage mixes its terrains in one batch instead, every robot with
its own difficulty level (`curriculum_schedule`, `env.config.TerrainLevels`).
"""

from __future__ import annotations

from collections.abc import Sequence

from agile_cli.env.config import EnvConfig, TerrainLevels
from agile_cli.env.terrain import MIX_SEPARATOR, mixed_terrains
from agile_cli.rl.config import CurriculumConfig, TrainConfig

THRESHOLD_EPOCHS = 10  # the train stage's last epochs whose mean reward a relative threshold scales


def curriculum_terrains(cfg: TrainConfig) -> tuple[str, ...]:
    """The curriculum stage's terrains, in order (`CurriculumConfig.stage_terrains`)."""
    return cfg.curriculum.stage_terrains


def curriculum_schedule(cfg: TrainConfig) -> tuple[TrainConfig, tuple[str, ...]]:
    """The curriculum stage's config and terrain schedule. Sequential: `cfg` and its terrains.
    Levels: the terrains mixed in one batch (`EnvConfig.terrain_levels`), a schedule of one
    entry named after them ("slopes+steps"), so there is nothing to move on to. Either way with
    the stage's ground friction range (`CurriculumConfig.friction`) and share of corner commands
    (`CurriculumConfig.corner_share`) where it sets them."""
    terrains = curriculum_terrains(cfg)
    env = cfg.env
    if cfg.curriculum.friction is not None:
        randomization = env.randomization.model_copy(deep=True)
        randomization.friction.range = cfg.curriculum.friction
        env = env.model_copy(update={"randomization": randomization})
    if cfg.curriculum.corner_share is not None:
        env = env.model_copy(update={"commands": env.commands.model_copy(update={"corner_share": cfg.curriculum.corner_share})})
    cfg = cfg.model_copy(update={"env": env})
    if cfg.curriculum.mode == "sequential":
        return cfg, terrains
    env = mixed_env(cfg.env, terrains, cfg.curriculum.levels)
    return cfg.model_copy(update={"env": env}), (MIX_SEPARATOR.join(terrains),)


def mixed_env(env: EnvConfig, terrains: tuple[str, ...], levels: int) -> EnvConfig:
    """`env` with `terrains` in one batch at `levels` levels each (`TerrainLevels`); its
    `terrain`, which only names the batch in logs, the last of them."""
    return env.model_copy(update={"terrain": terrains[-1], "terrain_levels": TerrainLevels(terrains=terrains, levels=levels)})


def entry_env(env: EnvConfig, entry: str) -> EnvConfig:
    """The env config of one entry of a sequential schedule: its terrain, or for a mix
    ("slopes+steps+cobbles") those terrains in one batch, each as written (terrain levels with
    one level: nothing graded)."""
    terrains = mixed_terrains(entry)
    if len(terrains) == 1:
        return env.model_copy(update={"terrain": entry})
    return mixed_env(env, terrains, levels=1)


def curriculum_epochs(cfg: TrainConfig, epochs: int | None = None) -> int:
    """The curriculum stage's epoch total: `epochs` if given, else the per-terrain budget
    times the number of entries (a mix is one)."""
    return epochs or cfg.curriculum.epochs_per_terrain * len(curriculum_terrains(cfg))


def relative_threshold(cfg: CurriculumConfig, train_rewards: Sequence[float]) -> float:
    """`relative_threshold` x the mean of the last `THRESHOLD_EPOCHS` of the train stage's
    per-epoch mean rewards (at least one)."""
    recent = list(train_rewards)[-THRESHOLD_EPOCHS:]
    return cfg.relative_threshold * sum(recent) / len(recent)


class CurriculumState:
    """Fig. 5C schedule: index into the terrain list, the run of good epochs and the epochs
    spent on the current terrain (moving on needs both: `patience` good epochs in a row and
    at least `min_epochs` on the terrain)."""

    def __init__(self, terrains: tuple[str, ...], threshold: float, patience: int, min_epochs: int = 0):
        self.terrains, self.threshold, self.patience, self.min_epochs = terrains, threshold, patience, min_epochs
        self.index, self.streak, self.epochs_on_terrain = 0, 0, 0

    @classmethod
    def for_training(cls, cfg: TrainConfig, terrains: tuple[str, ...] | None = None,
                     threshold: float | None = None) -> CurriculumState:
        """The schedule of a training stage: `terrains` (default: just `cfg.env.terrain`),
        moving on at `threshold` (default: `cfg.curriculum.reward_threshold`; never if neither)."""
        if threshold is None:
            threshold = cfg.curriculum.reward_threshold
        return cls(terrains or (cfg.env.terrain,), float("inf") if threshold is None else threshold,
                   cfg.curriculum.patience_epochs, cfg.curriculum.min_epochs_per_terrain)

    @property
    def terrain(self) -> str:
        return self.terrains[self.index]

    @property
    def reason(self) -> str:
        """Why the schedule moves on, for the `/curriculum` message."""
        floor = f", after at least {self.min_epochs} epochs on it" if self.min_epochs else ""
        return f"reward >= {self.threshold:.4g} for {self.patience} epochs{floor}"

    def observe(self, mean_reward: float) -> str | None:
        """Feed one epoch's reward; returns the next terrain when it is time to move on."""
        self.streak = self.streak + 1 if mean_reward >= self.threshold else 0
        self.epochs_on_terrain += 1
        ready = self.streak >= self.patience and self.epochs_on_terrain >= self.min_epochs
        if ready and self.index + 1 < len(self.terrains):
            self.index += 1
            self.streak = self.epochs_on_terrain = 0
            return self.terrain
        return None

    def state_dict(self) -> dict:
        return {"index": self.index, "streak": self.streak, "epochs_on_terrain": self.epochs_on_terrain}

    def load_state_dict(self, d: dict) -> None:
        self.index, self.streak = int(d["index"]), int(d["streak"])
        # checkpoints before the floor existed: their runs have none, so the count never decides
        self.epochs_on_terrain = int(d.get("epochs_on_terrain", 0))

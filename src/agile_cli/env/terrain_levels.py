"""Terrain levels (`TerrainLevels`, legged_gym's): the grounds of a mixed batch, the rule that
moves a robot up or down a level when its episode ends, and how far each terrain's robots
have come. `A1Batch` holds each env's terrain and level and swaps its model on a change."""

from __future__ import annotations

import numpy as np

from agile_cli.env.config import EnvConfig, TerrainLevels
from agile_cli.env.terrain import level_terrain


def ground_names(cfg: EnvConfig) -> list[str]:
    """The batch's grounds: one, or with terrain levels one per (terrain, level), ground index
    terrain * levels + level."""
    levels = cfg.terrain_levels
    return [cfg.terrain] if levels is None else \
        [level_terrain(t, k, levels.levels) for t in levels.terrains for k in range(levels.levels)]


def next_levels(levels: TerrainLevels, level: np.ndarray, fell: np.ndarray, tracking: np.ndarray,
                rng: np.random.Generator) -> np.ndarray:
    """The levels after episodes that ended at `level`: one down after a fall, one up with a
    mean tracking term r_lv of at least `promote_tracking`, and from the top to a random level."""
    level = level + (~fell & (tracking >= levels.promote_tracking)) - fell
    beyond = level >= levels.levels
    level[beyond] = rng.integers(0, levels.levels, size=int(beyond.sum()))
    return np.maximum(level, 0)


def level_shares(levels: TerrainLevels, env_level: np.ndarray, env_terrain: np.ndarray) -> dict[str, float]:
    """Mean level of the robots on each terrain, as a share of the top level (0: all on the
    easiest, 1: all on the paper's terrain)."""
    if levels.levels == 1:  # the one level is the paper's terrain
        return {name: 1.0 for name in levels.terrains}
    return {name: float(env_level[env_terrain == t].mean() / (levels.levels - 1))
            if (env_terrain == t).any() else 0.0 for t, name in enumerate(levels.terrains)}

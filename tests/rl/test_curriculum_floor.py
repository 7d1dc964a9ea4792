"""The curriculum's floor on epochs per terrain (`curriculum.min_epochs_per_terrain`)."""

import pytest

from agile_cli.rl.config import ConfigError, CurriculumConfig, resolve_config
from agile_cli.rl.curriculum import CurriculumState


def moves(state: CurriculumState, rewards: list[float]) -> list[tuple[int, str]]:
    """(1-based epoch, terrain moved to) for every move the schedule makes on `rewards`."""
    return [(epoch, terrain) for epoch, r in enumerate(rewards, 1) if (terrain := state.observe(r))]


def test_without_a_floor_the_reward_alone_decides():
    state = CurriculumState(("slopes", "steps", "cobbles"), threshold=1.0, patience=2)
    assert moves(state, [2.0] * 6) == [(2, "steps"), (4, "cobbles")]


def test_the_floor_holds_a_terrain_that_met_the_threshold_early():
    # patience 2 is held from epoch 2 on; the floor of 5 keeps each terrain until its 5th epoch
    state = CurriculumState(("slopes", "steps", "cobbles"), threshold=1.0, patience=2, min_epochs=5)
    assert moves(state, [2.0] * 12) == [(5, "steps"), (10, "cobbles")]


def test_the_floor_does_not_excuse_the_patience():
    # 5 epochs on slopes, but the good run starts at epoch 5: patience met at epoch 6
    state = CurriculumState(("slopes", "steps"), threshold=1.0, patience=2, min_epochs=5)
    assert moves(state, [0.0, 0.0, 0.0, 0.0, 2.0, 2.0]) == [(6, "steps")]


def test_resume_keeps_the_epochs_on_the_terrain():
    a = CurriculumState(("slopes", "steps"), threshold=1.0, patience=2, min_epochs=5)
    moves(a, [2.0] * 3)
    b = CurriculumState(("slopes", "steps"), threshold=1.0, patience=2, min_epochs=5)
    b.load_state_dict(a.state_dict())
    assert moves(b, [2.0, 2.0]) == [(2, "steps")]  # epochs 4 and 5 of slopes
    old = CurriculumState(("slopes", "steps"), threshold=1.0, patience=2)
    old.load_state_dict({"index": 0, "streak": 1})  # a checkpoint from before the floor
    assert moves(old, [2.0]) == [(1, "steps")]


def test_the_small_preset_sets_a_floor_and_a_floor_above_the_budget_is_refused():
    assert resolve_config("small").curriculum.min_epochs_per_terrain == 150
    assert resolve_config("paper").curriculum.min_epochs_per_terrain == 0  # the paper's rule
    with pytest.raises(ValueError, match="min_epochs_per_terrain"):
        CurriculumConfig(min_epochs_per_terrain=301, epochs_per_terrain=300)
    with pytest.raises(ConfigError, match="min_epochs_per_terrain"):
        resolve_config("small", overrides=["curriculum.min_epochs_per_terrain=201"])

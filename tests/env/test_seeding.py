"""Named random streams: today's numbers kept, one stream per stage and terrain, exact resume."""

from pathlib import Path

import numpy as np
import pytest
import torch

from agile_cli.env.seeding import STAGE_STREAMS as STAGES, STREAMS, rng, seed_sequence, stage_seed
from agile_cli.rl.config import resolve_config
from agile_cli.rl.runner import Trainer
from agile_cli.tracking.manifest import MetricsLog

SEEDS = (0, 3, 12345, 2**40 + 7)
# The hand-numbered streams as the code wrote them before the table: results depend on them.
HAND_NUMBERED = {"randomization": 1, "push_clock": 2, "push_test_magnitudes": 1, "disturbance_directions": 2,
                 "omni_commands": 3}


@pytest.mark.parametrize("seed", SEEDS)
def test_named_streams_draw_what_the_hand_numbered_ones_drew(seed):
    assert np.array_equal(rng(seed, "sim").random(8), np.random.default_rng(seed).random(8))
    for name, number in HAND_NUMBERED.items():
        assert np.array_equal(rng(seed, name).random(8), np.random.default_rng([seed, number]).random(8)), name


def test_every_stream_is_in_the_table_and_unknown_names_are_refused():
    assert set(STREAMS) == {"sim", "stage_env", "latency", *HAND_NUMBERED}
    for new in ("stage_env", "latency"):  # a new stream takes a new number
        assert STREAMS[new] not in HAND_NUMBERED.values()
    assert STREAMS["stage_env"] != STREAMS["latency"]
    with pytest.raises(KeyError, match="unknown random stream"):
        rng(0, "pushes")
    with pytest.raises(ValueError):
        seed_sequence(0, "sim", 1)  # would be [seed, 1], the randomization stream
    with pytest.raises(KeyError, match="unknown training stage"):
        stage_seed(0, "finetune", 0)


def test_train_stage_index_0_is_the_run_seed_and_every_other_env_has_its_own():
    assert stage_seed(7, "train", 0) == 7
    seeds = {stage_seed(7, stage, i) for stage in STAGES for i in range(4)}
    assert len(seeds) == len(STAGES) * 4
    assert stage_seed(7, "curriculum", 1) == stage_seed(7, "curriculum", 1)  # a function of its inputs
    assert stage_seed(7, "curriculum", 1) != stage_seed(8, "curriculum", 1)
    assert all(0 <= s < 2**63 for s in seeds)
    draws = {tuple(np.random.default_rng(s).random(4)) for s in seeds}
    assert len(draws) == len(seeds)


def _cfg(**extra: str):
    overrides = ["env.threads=2", "torch_threads=1", "epochs=3", "curriculum.patience_epochs=1",
                 *(f"{k}={v}" for k, v in extra.items())]
    return resolve_config("smoke", overrides=overrides, seed=3)


def _draws(trainer: Trainer) -> dict[str, np.ndarray]:
    """What a freshly built env drew: reset + commands, time budgets, push phases, models."""
    sim = trainer.env.sim
    return {"command": sim.command.copy(), "state": sim.state.copy(), "episode_limit": sim.episode_limit.copy(),
            "push_clock": sim.push_clock.copy(), "friction": np.array([m.geom_friction[0, 0] for m in sim.models])}


def test_a_new_terrain_does_not_replay_the_first_envs_streams(tmp_path):
    # same terrain twice: before per-terrain seeds the second env was a replay of the first
    cfg = _cfg(epochs="1")
    trainer = Trainer(cfg, tmp_path, terrains=("flat", "flat"), stage="curriculum", terrain_reward_threshold=-1e9)
    try:
        first = _draws(trainer)
        assert trainer.env_seed == stage_seed(3, "curriculum", 0) != cfg.seed  # not the train stage's env
        trainer.train()
        assert trainer.curriculum.index == 1 and trainer.env_seed == stage_seed(3, "curriculum", 1)
        second = _draws(trainer)
    finally:
        trainer.close()
    for key in first:
        assert not np.array_equal(first[key], second[key]), f"{key} replayed on the new terrain"


def test_train_stage_env_is_seeded_with_the_run_seed(tmp_path):
    trainer = Trainer(_cfg(), tmp_path)
    try:
        assert trainer.env_seed == 3
        reference = np.random.default_rng([3, 1])  # the randomization stream, drawn as before
        lo, hi = trainer.cfg.env.randomization.friction.range
        friction = reference.uniform(lo, hi, size=trainer.cfg.env.num_envs)
        assert np.array_equal([m.geom_friction[0, 0] for m in trainer.env.sim.models], friction)
    finally:
        trainer.close()


def _weights(trainer: Trainer) -> dict:
    return trainer.policy_weights()


def _curriculum_trainer(run: Path, resume: bool) -> Trainer:
    return Trainer(_cfg(), run, terrains=("flat", "slopes"), stage="curriculum", terrain_reward_threshold=-1e9,
                   resume=resume)


def test_curriculum_resumed_after_a_transition_is_bit_identical(tmp_path):
    ref = _curriculum_trainer(tmp_path / "ref", resume=False)
    ref.train()  # moves to slopes after epoch 0
    ref_weights = _weights(ref)
    ref.close()
    first = _curriculum_trainer(tmp_path / "cut", resume=False)
    first.train(time_budget_s=1e-9)  # epoch 0, the transition, a checkpoint, stop
    assert first.curriculum.index == 1
    first.close()
    resumed = _curriculum_trainer(tmp_path / "cut", resume=True)
    assert resumed.start_epoch == 1 and resumed.curriculum.terrain == "slopes"
    assert resumed.env_seed == stage_seed(3, "curriculum", 1)  # the env of the terrain it had reached
    resumed.train()
    cut_weights = _weights(resumed)
    resumed.close()
    ref_m = MetricsLog.read(tmp_path / "ref" / "metrics.jsonl")
    cut_m = MetricsLog.read(tmp_path / "cut" / "metrics.jsonl")
    assert [r["terrain"] for r in cut_m] == ["flat", "slopes", "slopes"]
    assert [r["mean_reward"] for r in cut_m] == [r["mean_reward"] for r in ref_m]
    for part in ("actor", "critic"):
        for k in ref_weights[part]:
            assert torch.equal(ref_weights[part][k], cut_weights[part][k]), f"{part}.{k} differs"


def test_resume_as_another_stage_is_refused(tmp_path):
    first = _curriculum_trainer(tmp_path, resume=False)
    first.train(time_budget_s=1e-9)
    first.close()
    from agile_cli.rl.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="'curriculum' stage"):
        Trainer(_cfg(), tmp_path, terrains=("flat", "slopes"), resume=True)

"""Named random streams, all derived from one seed.

Every random number of a run or an evaluation comes from its seed (`TrainConfig.seed`, an
evaluation's `seed`) through `numpy.random.SeedSequence`: `rng(seed, "randomization")` is
`default_rng(SeedSequence([seed, 1]))`. `STREAMS` names each sub-stream once, by what it
is for; code asks for a stream by name, never by number.

The numbers are fixed. They are the ones the code wrote by hand before this table
(`default_rng([seed, 1])`, `[seed, 2]`, `[seed, 3]`), and `default_rng([seed, k])` draws
the same numbers as `default_rng(SeedSequence([seed, k]))`, so training runs, resumed
checkpoints and evaluation results stay bit-identical to what they were. Renumbering a
stream changes every result that uses it; a new stream takes a number no stream has.

Some streams share a number because the code used one number for two purposes; they are
kept apart by name and keep the number, so results do not change. They never feed the
same simulation's draws in a way that matters:
  1  "randomization" (the training env's model copies) and "push_test_magnitudes" (impact
     and mirror push tests): the push tests' env has randomization off, so it draws no models.
  2  "push_clock" (each env's push phase) and "disturbance_directions" (evaluation): the
     evaluation env has randomization off, so its push clock is drawn but never used.

`stage_seed` gives the env seed of each training stage and terrain: a curriculum builds a
new env for every terrain, and one seed for all of them would replay the first env's
resets, commands and randomization draws on every new terrain.
"""

from __future__ import annotations

import numpy as np

from agile_cli.choices import TRAINING_STAGES

# name -> sub-stream number under the seed; None: the seed itself (`default_rng(seed)`).
STREAMS: dict[str, int | None] = {
    "sim": None,  # an env's resets, commands, observation/action noise, push velocities
    "randomization": 1,  # an env's domain-randomized model copies (drawn once, at construction)
    "push_clock": 2,  # an env's random push phases (drawn once, at construction)
    "push_test_magnitudes": 1,  # impact-test and mirror-evaluation push speeds
    "disturbance_directions": 2,  # horizontal directions of the evaluation's pushes and forces
    "omni_commands": 3,  # the omnidirectional-tracking evaluation's commands
    "stage_env": 4,  # env seeds of training stages and terrains (`stage_seed`)
    "latency": 5,  # an env's randomized control latency (drawn once, at construction)
}

# training stage -> its number in the "stage_env" stream (a stage's terrains are numbered by index)
STAGE_STREAMS: dict[str, int] = {stage: number for number, stage in enumerate(TRAINING_STAGES)}


def seed_sequence(seed: int, stream: str, *path: int) -> np.random.SeedSequence:
    """The SeedSequence of `stream` under `seed`, optionally further down `path` (ints)."""
    if stream not in STREAMS:
        raise KeyError(f"unknown random stream {stream!r}; streams are {', '.join(STREAMS)}")
    number = STREAMS[stream]
    if number is None:
        if path:  # [seed, k] is a numbered stream: "sim" has no sub-streams
            raise ValueError(f"stream {stream!r} is the seed itself and takes no path")
        return np.random.SeedSequence(seed)
    return np.random.SeedSequence([seed, number, *path])


def rng(seed: int, stream: str, *path: int) -> np.random.Generator:
    """A Generator on `stream` under `seed` (see `STREAMS`)."""
    return np.random.default_rng(seed_sequence(seed, stream, *path))


def stage_seed(seed: int, stage: str, index: int) -> int:
    """The env seed of terrain `index` of training `stage` in a run seeded `seed`.

    ("train", 0) is the run seed itself, so the train stage's env draws what it always
    has; every other (stage, index) gets its own 63-bit seed from the "stage_env" stream."""
    if stage not in STAGE_STREAMS:
        raise KeyError(f"unknown training stage {stage!r}; stages are {', '.join(STAGE_STREAMS)}")
    if index < 0:
        raise ValueError(f"terrain index must be >= 0, got {index}")
    if (stage, index) == ("train", 0):
        return int(seed)
    word = seed_sequence(seed, "stage_env", STAGE_STREAMS[stage], index).generate_state(1, np.uint64)[0]
    return int(word) >> 1  # 63 bits: stays a valid int64 wherever it is stored

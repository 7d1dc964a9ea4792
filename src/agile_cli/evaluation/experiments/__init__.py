"""The experiments of the paper's RESULTS section, in simulation (Fig. 1A/1B, Fig. 2, Movies S3-S6).

Each experiment is one `Experiment` (result.py): its run function, its figure and its
report text, next to each other in the module of its family:
  speed.py        Fig. 1A linear speed
  turning.py      Fig. 1B angular speed
  tracking.py     omnidirectional tracking and the command grid over the training ranges
  gait.py         Fig. 2 foot trajectories and stepping frequency, Movie S6 energy
  disturbance.py  Movie S4: pushes, roll impulses and a steady force (standing, trotting, running)
  drop.py         Movie S4: the drop of a walking robot
  roll.py         Movie S4, Fig. 4A: the recovery from 45-50 degrees of roll on one foot
  terrain.py      Movie S5 and unseen terrains
  ladders.py      Fig. 5C further: steps and slopes beyond training, up to where they break
  rope.py         Movie S3: the rope-guided entertainment mode
`EXPERIMENTS` lists them once, in the suite's order; the suite, the figures and the report
all read it. protocol.py holds the protocol every experiment follows (settling, commands),
result.py what an experiment returns and the statistics helpers; recovery.py what the
disturbance experiments share (gaits, when a robot has recovered); the simulator-state edits
they make are `env.state_edits`; traversal.py how the terrain experiments walk a batch
across a terrain's maps.
"""

from __future__ import annotations

from agile_cli.choices import EXPERIMENTS as EXPERIMENT_NAMES
from agile_cli.evaluation.experiments.disturbance import DISTURBANCE, anti_disturbance
from agile_cli.evaluation.experiments.drop import DROP, drop_test
from agile_cli.evaluation.experiments.gait import ENERGY, FOOT_TRAJECTORIES, energy_and_impacts, foot_trajectories
from agile_cli.evaluation.experiments.ladders import BREAKING_POINTS, breaking_points
from agile_cli.evaluation.experiments.recovery import recovery_ok
from agile_cli.evaluation.experiments.result import Experiment, ExperimentResult
from agile_cli.evaluation.experiments.roll import ROLL_RECOVERY, roll_recovery
from agile_cli.evaluation.experiments.rope import (
    ROPE, ROPE_DECAY, ROPE_GAIN, ROPE_MAX_FORCE, ROPE_SLACK, ROPE_STIFFNESS, rope_command, rope_force, rope_guidance,
)
from agile_cli.evaluation.experiments.speed import LINEAR_SPEED, linear_speed_tracking
from agile_cli.evaluation.experiments.terrain import TERRAINS, terrain_traversal
from agile_cli.evaluation.experiments.tracking import (
    COMMAND_GRID, OMNIDIRECTIONAL, command_grid, omnidirectional_tracking,
)
from agile_cli.evaluation.experiments.turning import ANGULAR_SPEED, analyse_turns, angular_speed_tracking

EXPERIMENTS: dict[str, Experiment] = {experiment.name: experiment for experiment in (
    LINEAR_SPEED,  # Fig. 1A
    ANGULAR_SPEED,  # Fig. 1B
    OMNIDIRECTIONAL,  # the training command ranges, all directions
    COMMAND_GRID,  # the worst command of a grid over the training ranges, from rest and walking
    FOOT_TRAJECTORIES,  # Fig. 2
    DISTURBANCE,  # Movie S4: pushes, standing, trotting and running
    ROLL_RECOVERY,  # Movie S4: from 45-50 degrees of roll on one foot
    DROP,  # Movie S4: lifted while walking, dropped
    TERRAINS,  # Movie S5 and unseen terrains, out of sample
    BREAKING_POINTS,  # Fig. 5C asked further: steps and slopes beyond training, up to where survival breaks
    ENERGY,  # Movie S6
    ROPE,  # Movie S3
)}
assert tuple(EXPERIMENTS) == EXPERIMENT_NAMES  # one list: the CLI's help reads the names without loading this package

__all__ = [
    "EXPERIMENTS", "Experiment", "ExperimentResult",
    "linear_speed_tracking", "angular_speed_tracking", "omnidirectional_tracking", "foot_trajectories",
    "command_grid", "roll_recovery", "anti_disturbance", "drop_test", "terrain_traversal", "breaking_points",
    "energy_and_impacts", "rope_guidance",
    "analyse_turns", "recovery_ok", "rope_command", "rope_force",
    "ROPE_DECAY", "ROPE_GAIN", "ROPE_MAX_FORCE", "ROPE_SLACK", "ROPE_STIFFNESS",
]

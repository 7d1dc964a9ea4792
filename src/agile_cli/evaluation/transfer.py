"""The transfer evaluation (issue 32): the run's controller on an A1 it did not train on, and the
`transfer` targets it is judged by, declared beside the conditions that measure them.

Two conditions, each an evaluation of its own under `RUN/evaluate/<folder>/` (`suite.run_transfer`:
`suite.run_suite` with other motors or another robot description; the evaluate stage runs them
with `transfer`):
  the second description  `robot/descriptions/a1_independent.xml` (joint damping 2 N*m*s/rad,
                          friction loss 0.2, its own contacts and 2 ms steps, as common MuJoCo A1
                          models have) with ideal motors and 20 ms latency: its damping already
                          stands for the motor's back-EMF and gear losses (the A1 envelope's slope
                          is 33.5 / 21 = 1.6 N*m*s/rad), so the A1 motor on top would count it twice;
  the A1 motor            the training model with the A1 motor's torque-speed envelope and 20 ms latency.
Every figure here is out of sample for the robot (another description or motor), in sample for the
ground (flat, the training kind).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agile_cli.evaluation.experiments.result import Target
from agile_cli.robot.description import SECOND_DESCRIPTION

FLAT_SPEEDS = (0.5, 1.0, 1.5, 2.0)  # m/s, the flat check's commands on the second description
LATENCY_S = 0.02  # the latency of both conditions: the randomization's upper end


@dataclass(frozen=True)
class Condition:
    folder: str  # under RUN/evaluate/: `suite.variant_label` of its env (a test checks they agree)
    experiments: tuple[str, ...]
    actuator: dict[str, Any]
    robot: Path | None = None


DESCRIPTION = Condition("robot-a1_independent-ideal-20ms", ("linear_speed", "omnidirectional", "disturbance"),
                        {"motor": "ideal", "latency_s": LATENCY_S}, SECOND_DESCRIPTION)
A1_MOTOR = Condition("a1-20ms", ("linear_speed", "omnidirectional"), {"motor": "a1", "latency_s": LATENCY_S})
CONDITIONS = (DESCRIPTION, A1_MOTOR)


def _on(condition: Condition, experiment: str, key: str, **bound: float) -> Target:
    return Target(experiment, key, set="transfer", variant=condition.folder, **bound)


TRANSFER_TARGETS = (
    # the second description: flat |vx err| at each of FLAT_SPEEDS, and falls at each
    _on(DESCRIPTION, "flat_check", "worst_abs_vx_err_mps", high=0.15),
    _on(DESCRIPTION, "flat_check", "worst_fall_rate", high=0.05),
    _on(DESCRIPTION, "omnidirectional", "xy_error_mps", high=0.3),
    _on(DESCRIPTION, "omnidirectional", "fall_rate", high=0.05),
    # passed (at the gait before, no fall, at it again after: the measuring stick's), not survived only
    _on(DESCRIPTION, "disturbance", "trot_push_passed_upto_2mps", low=0.9),
    _on(DESCRIPTION, "linear_speed", "top_speed_median_best_1s_mps", low=2.5),
    # the training model on the A1 motor
    _on(A1_MOTOR, "linear_speed", "top_speed_median_best_1s_mps", low=4.0),
    _on(A1_MOTOR, "omnidirectional", "xy_error_mps", high=0.15),
    _on(A1_MOTOR, "omnidirectional", "fall_rate", high=0.0),
)

"""The impact test training field (paper S4, Fig. 5D): find a policy's advantage side.

What: with a zero velocity command the robot is pushed sideways again and again, to the
right in even-numbered tests and to the left in odd-numbered ones. A push *sets* the
trunk's lateral velocity to V_y, drawn uniformly from (-V_max, 0) for a right push and
from (0, V_max) for a left push. A fall counts for the side of its test (falltoright /
falltoleft) and ends that test (the robot is reset). After a round of 30 tests:

    falls to the right >  falls to the left  -> left advantage (the right side is weaker)
    falls to the right <  falls to the left  -> right advantage
    equal and not zero                       -> V_max halves, next round
    equal and zero                           -> V_max x 1.5, next round

and rounds repeat until one side is weaker, or `max_rounds` have passed ("undecided").
Every round and the result also carry a two-sided Fisher exact `p_value` of the falls by
side and `significant` (p < 0.05): the rule decides on any difference, so a round of 3
against 4 falls decides, and the p-value says how much that decision is worth.
The decision rule is the pure function `next_round`; the simulation is `run_impact_test`.

Conventions and choices the paper leaves open (all in `ImpactTestConfig`):
* A test lasts `settle_s + pushes_per_test * interval_s`: the robot stands for `settle_s`
  after its reset, then gets a push every `interval_s` ("every once in a while t"), and
  has `interval_s` after its last push to recover. A fall at any time in the test counts.
* Sides follow the code base (`env.core.command_side`): left = +y of the robot. The push
  sets the horizontal velocity component across the robot's heading (the body's lateral
  axis with the tilt removed), keeping the forward and vertical components.
* A fall is any termination of the simulation: a trunk or hip contact, a tilt past the
  termination angle, or a diverged simulation.
* Every test starts from a fresh reset (standing, small random joint offsets, random
  position and heading). In the paper, a test that did not end in a fall hands its
  final state to the next test; here all tests of a round run at once.

Replicas (statistical power): a round runs `replicas` copies of its `tests_per_round`
tests at once, as `replicas * tests_per_round` environments of one batch; environment e
runs test `e % tests_per_round`, so half of them push right and half left, every push
with its own random V_y. falls_right / falls_left count the right- / left-pushed tests
(over all replicas) that ended in a fall, and the rule above is applied to these counts
unchanged. `replicas = 1` is exactly the paper's round of 30 tests.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import numpy as np
from scipy import stats
from pydantic import BaseModel, ConfigDict, NonNegativeFloat, NonNegativeInt, PositiveFloat, PositiveInt, field_validator

from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.env.state_edits import set_trunk_velocity
from agile_cli.run.controller import load_controller
from agile_cli.run.stages import inputs_hash, require_complete, run_checkpointed, stage_dir
from agile_cli.tracking.manifest import code_version, config_hash, write_json_atomic
from agile_cli.tracking.mcap_log import McapLogWriter
from agile_cli.tracking.schemas import EVENT_TOPIC, IMPACT_TEST_TOPIC

Advantage = Literal["left", "right"]
Outcome = Literal["left", "right", "undecided"]

RESULT_FILE = "result.json"
LOG_FILE = "impact_test.mcap"

Policy = Callable[[np.ndarray], np.ndarray]
"""numpy observations (N, 48) -> numpy actions (N, 12)."""


class ImpactTestConfig(BaseModel):
    """Parameters of the impact test; defaults are the paper's where it gives them."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    interval_s: PositiveFloat = 2.0  # time between pushes (the paper's t, value not given)
    pushes_per_test: PositiveInt = 3  # a test's length in pushes (not given in the paper)
    settle_s: NonNegativeFloat = 1.0  # standing time after a reset before the first push
    tests_per_round: PositiveInt = 30  # paper: totaltestnumber = 30
    replicas: PositiveInt = 4  # copies of each round's tests run at once (1 = the paper)
    v_max0: PositiveFloat = 1.0  # paper: V_max = 1 (m/s)
    max_rounds: PositiveInt = 10
    seed: NonNegativeInt = 0

    @field_validator("tests_per_round")
    @classmethod
    def _even(cls, n: int) -> int:
        if n % 2:
            raise ValueError(f"tests_per_round must be even (half push right, half left), got {n}")
        return n

    @property
    def num_envs(self) -> int:
        return self.tests_per_round * self.replicas

    @property
    def test_duration_s(self) -> float:
        return self.settle_s + self.pushes_per_test * self.interval_s


class RoundRecord(BaseModel):
    """One round: the V_max it pushed with, the falls by side, and its decision (if any)."""

    round: int
    v_max: float
    falls_left: int
    falls_right: int
    tests: int  # tests in the round, both sides, all replicas
    result: Advantage | None
    # Evidence beyond the paper's rule: two-sided Fisher exact test of "falls are as likely
    # on either side" (left-pushed vs right-pushed tests); the rule itself is unchanged.
    p_value: float = 1.0
    significant: bool = False  # p_value < SIGNIFICANCE


class ImpactTestResult(BaseModel):
    """What `result.json` holds: the outcome, the rounds that led to it, the settings."""

    result: Outcome
    v_max: float  # the V_max of the last round (the deciding one, if decided)
    rounds: list[RoundRecord]
    config: ImpactTestConfig
    policy_source: str = ""
    p_value: float | None = None  # the deciding round's (None when undecided)
    significant: bool = False


# ----------------------------------------------------------------------------- decision rule
SIGNIFICANCE = 0.05


def side_p_value(falls_left: int, falls_right: int, tests: int) -> float:
    """Two-sided Fisher exact p of falls by side, `tests` split evenly between the sides."""
    per_side = tests // 2
    table = [[falls_left, per_side - falls_left], [falls_right, per_side - falls_right]]
    return float(stats.fisher_exact(table, alternative="two-sided").pvalue)


def next_round(falls_right: int, falls_left: int, v_max: float) -> tuple[Advantage | None, float]:
    """Step 3 of S4: (advantage side or None to go on, V_max of the next round)."""
    if falls_right > falls_left:
        return "left", v_max
    if falls_right < falls_left:
        return "right", v_max
    if falls_right > 0:
        return None, 0.5 * v_max
    return None, 1.5 * v_max


# ----------------------------------------------------------------------------- simulation
def set_lateral_velocity(sim: A1Batch, vy: np.ndarray, mask: np.ndarray) -> None:
    """Set the trunk's horizontal velocity across its heading to `vy` (m/s, + = left)
    in the environments of `mask`, and refresh the observations to the pushed state."""
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return
    yaw = sim.trunk_yaw()[idx]  # heading of the trunk's forward axis
    lateral = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], axis=1)
    v = sim.qvel[idx, :3]  # world-frame trunk velocity
    current = np.einsum("ni,ni->n", v, lateral)
    set_trunk_velocity(sim, v + (vy[idx] - current)[:, None] * lateral, mask)


def push_test_env_config(base: EnvConfig, cfg: ImpactTestConfig, num_envs: int) -> EnvConfig:
    """Nominal model, flat ground, no random pushes; episodes longer than one test."""
    return base.nominal(num_envs, terrain="flat", duration_s=cfg.test_duration_s)


def run_push_tests(sim: A1Batch, act: Policy, push_sign: np.ndarray, v_max: float, cfg: ImpactTestConfig,
                   rng: np.random.Generator, *, on_reset: Callable[[np.ndarray], None] | None = None,
                   on_obs: Callable[[np.ndarray], None] | None = None) -> np.ndarray:
    """One test per environment, all at once; returns which tests ended in a fall (N,).

    push_sign (N,): -1 pushes right, +1 pushes left. on_reset(mask) is told which
    environments were reset (a stateful controller resets its state there); on_obs gets
    the observations of the environments still in their test, before each step.
    """
    n = sim.num_envs
    everyone = np.ones(n, dtype=bool)
    sim.reset(everyone)
    obs = sim.set_command(np.zeros(3))
    if on_reset is not None:
        on_reset(everyone)
    dt = sim.cfg.control_dt
    settle, every = int(round(cfg.settle_s / dt)), max(int(round(cfg.interval_s / dt)), 1)
    push_steps = {settle + k * every for k in range(cfg.pushes_per_test)}
    in_test = everyone.copy()
    fell = np.zeros(n, dtype=bool)
    for t in range(settle + cfg.pushes_per_test * every):
        if t in push_steps:
            set_lateral_velocity(sim, push_sign * rng.uniform(0.0, v_max, size=n), in_test)
            obs = sim.obs
        if on_obs is not None:
            on_obs(obs[in_test])
        step = sim.step(act(obs))
        fell |= step.terminated & in_test
        in_test &= ~step.terminated
        obs = step.obs
        done = step.terminated | step.truncated
        if done.any():
            # The test of a fallen robot is over; it stands on, reset, outside the count.
            sim.reset(done)
            obs = sim.set_command(np.zeros(3), mask=done)
            if on_reset is not None:
                on_reset(done)
    return fell


def round_push_signs(cfg: ImpactTestConfig) -> np.ndarray:
    """(replicas * tests_per_round,) push direction of every environment: test index
    e % tests_per_round, even -> right (-1), odd -> left (+1)."""
    test = np.arange(cfg.num_envs) % cfg.tests_per_round
    return np.where(test % 2 == 0, -1.0, 1.0)


def run_impact_test(act: Policy, env_cfg: EnvConfig, cfg: ImpactTestConfig,
                    on_round: Callable[[RoundRecord], None] | None = None) -> ImpactTestResult:
    """Rounds of push tests with the V_max rule until a side is weaker or max_rounds."""
    push_sign = round_push_signs(cfg)
    sim = A1Batch(push_test_env_config(env_cfg, cfg, cfg.num_envs), seed=cfg.seed)
    rng = seeded_rng(cfg.seed, "push_test_magnitudes")  # apart from the sim's resets
    rounds: list[RoundRecord] = []
    v_max = cfg.v_max0
    try:
        for number in range(cfg.max_rounds):
            fell = run_push_tests(sim, act, push_sign, v_max, cfg, rng)
            falls_right, falls_left = int((fell & (push_sign < 0)).sum()), int((fell & (push_sign > 0)).sum())
            result, next_v_max = next_round(falls_right, falls_left, v_max)
            p = side_p_value(falls_left, falls_right, cfg.num_envs)
            record = RoundRecord(round=number, v_max=v_max, falls_left=falls_left, falls_right=falls_right,
                                 tests=cfg.num_envs, result=result, p_value=p, significant=p < SIGNIFICANCE)
            rounds.append(record)
            if on_round is not None:
                on_round(record)
            if result is not None:
                return ImpactTestResult(result=result, v_max=v_max, rounds=rounds, config=cfg,
                                        p_value=record.p_value, significant=record.significant)
            v_max = next_v_max
    finally:
        sim.close()
    return ImpactTestResult(result="undecided", v_max=rounds[-1].v_max, rounds=rounds, config=cfg)


# ----------------------------------------------------------------------------- stage
def impact_test_stage(run_dir: Path, cfg: ImpactTestConfig, *, force: bool = False,
                      on_round: Callable[[RoundRecord], None] | None = None,
                      log: Callable[[str], None] = print) -> tuple[bool, ImpactTestResult]:
    """The `impact-test` stage of a run: (skipped, result).

    Needs a complete train stage (StageError otherwise). Tests the run's policy
    (`load_policy`: the curriculum's if finished, else train's) and writes
    `RUN/impact-test/result.json`, `RUN/impact-test/impact_test.mcap` (one
    `/impact_test` message per round, `/event` messages at start and end) and the marker.
    """
    run_dir = Path(run_dir)
    require_complete(run_dir, "train")
    controller = load_controller(run_dir, "policy")
    train_cfg, source = controller.cfg, controller.source
    settings = cfg.model_dump(mode="json")
    h = inputs_hash(settings, Path(source), code_version())
    outcome: list[ImpactTestResult] = []

    def run(out: Path) -> list[Path]:
        log_path, result_path = out / LOG_FILE, out / RESULT_FILE
        log_path.unlink(missing_ok=True)  # an MCAP log is never overwritten in place
        with McapLogWriter(log_path) as mcap:
            mcap.write(EVENT_TOPIC, {"event": "impact_test_start", "policy": source, "config": settings})

            def record(r: RoundRecord) -> None:
                mcap.write(IMPACT_TEST_TOPIC, r.model_dump())
                if on_round is not None:
                    on_round(r)

            result = run_impact_test(controller.act, train_cfg.env, cfg, on_round=record)
            result.policy_source = source
            mcap.write(EVENT_TOPIC, {"event": "impact_test_result", "result": result.result, "v_max": result.v_max})
        write_json_atomic(result_path, result.model_dump(mode="json"))
        outcome.append(result)
        return [result_path, log_path]

    stage = run_checkpointed(run_dir, "impact-test", h, config_hash(settings), run, force=force, log=log)
    if stage.skipped:
        return True, read_result(run_dir)
    return False, outcome[0]


def read_result(run_dir: Path) -> ImpactTestResult:
    """The result of a run's finished impact-test stage."""
    path = stage_dir(Path(run_dir), "impact-test") / RESULT_FILE
    return ImpactTestResult.model_validate(json.loads(path.read_text()))


"""Disturbances of Movie S4: pushes (standing, trotting, running) and roll impulses, the
recovery from 45-50 degrees of roll on one foot (Fig. 4A), and the drop of a walking robot.

Random numbers: the streams of `env.seeding` are fixed, so this module draws from
sub-streams of "disturbance_directions" (its number is unchanged): path 1 the push moments
and roll-impulse rates, 3 the roll-recovery starts, 4 the drop's release tilts.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.env.core import body_frame_quantities, quat_to_rotmat
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.evaluation.controllers import Controller
from agile_cli.evaluation.experiments.protocol import (
    SETTLE_S, _aligned, _commands, _draw_steps, _ramped_commands, _settle,
)
from agile_cli.evaluation.experiments.result import (
    Experiment, ExperimentResult, _fraction, _group_slices, _masked_max, _mean, _median, _nanmedian_rows,
    wilson_interval,
)
from agile_cli.evaluation.plots import _figure, _save
from agile_cli.evaluation.rollout import Rollout, Trace
from agile_cli.evaluation.signals import first_sustained, tilt_deg, yaw_of
from agile_cli.robot import a1
from agile_cli.robot.layout import LEGS


# ============================================================================ Movie S4: pushes
PUSH_SPEEDS = (0.5, 1.0, 1.5, 2.0, 2.5)  # m/s, instant horizontal velocity changes. Training pushes are uniform
# per axis in +-1 m/s (`env.config.PushConfig`), up to 1.41 m/s in magnitude: 0.5 and 1.0 m/s lie inside them
PUSH_DIRECTIONS = ("front", "front-left", "left", "rear-left", "rear", "rear-right", "right", "front-right")
# ... every 45 deg counter-clockwise from the robot's heading at the push (left = +y of the robot)
PUSH_TARGET_UPTO_MPS = 2.0  # the headline push shares count the pushes up to this size
TROT_PUSH_TARGET = 0.9  # target: trot_push_survival_upto_2mps >= this
GAIT_SPEEDS = {"stand": 0.0, "trot": 1.5, "run": 3.5}  # m/s forward command while pushed
ROLL_IMPULSE_RATES = (4.0, 6.0)  # rad/s, roll-rate change about the trunk's forward axis, uniform in this range,
# pivoting on the low-side feet (`add_roll_rate`): a stiff zero-action robot survives 3 rad/s (14 deg of tilt) and
# topples from 4 rad/s; about the trunk's centre instead, it survives 20 rad/s with 26 deg (the feet absorb it)
PUSH_FORCE_N = 40.0  # a steady horizontal force on the trunk (standing) ...
PUSH_FORCE_S = 1.0  # ... for this long
LIFT_HEIGHT = 0.7  # m, trunk height while held (paper: falls from 70 cm)
LIFT_S = 1.0  # s held in the air
COMMAND_RAMP_S = 1.0  # s the forward command takes to rise from zero to the gait's speed ...
ACCELERATE_S = 2.0  # ... within this long from the command's start to the disturbance window
DISTURBANCE_WINDOW_S = 0.6  # s; each robot's disturbance moment is uniform in this window (over a gait cycle)
BEFORE_PUSH_S = 0.5  # s: the forward speed before a push is averaged over this long
DISTURBANCE_OBSERVE_S = 4.0  # s watched after each disturbance ends
RECOVERY_SPEED = 0.3  # m/s: horizontal and vertical trunk speed below this ...
RECOVERY_TILT_DEG = 10.0  # ... and tilt below this ...
RECOVERY_MIN_CONTACTS = 2  # ... with at least this many feet on the ground ...
RECOVERY_HOLD_S = 0.5  # ... for this long without a break
# A push or roll at a gait is passed only if the robot was at that gait before it and is at it
# again at the end: a robot that stands when told to trot survives most pushes, and must fail.
GAIT_TOLERANCE = 0.25  # at a gait: mean forward speed within this share of the gait's command ...
RESUME_S = 1.0  # ... over BEFORE_PUSH_S before the disturbance, and over the last RESUME_S watched


def at_gait(forward_mps: np.ndarray, command_mps: np.ndarray) -> np.ndarray:
    """(N,) bool: a mean forward speed within GAIT_TOLERANCE of a moving gait's command
    (NaN, e.g. a robot already fallen, is not at its gait)."""
    with np.errstate(invalid="ignore"):
        return np.abs(forward_mps - command_mps) <= GAIT_TOLERANCE * command_mps


def resumed(trace: Trace, command_mps: np.ndarray, resume_s: float = RESUME_S) -> np.ndarray:
    """(N,) bool: standing over the last `resume_s` of the trace and, at a moving gait
    (command > 0), at it again (`at_gait` on the mean forward speed there); at zero command,
    balanced there (horizontal trunk speed below RECOVERY_SPEED, tilt below RECOVERY_TILT_DEG)."""
    last = slice(trace.steps - max(1, int(round(resume_s / trace.dt))), trace.steps)
    alive = trace.alive[last].all(axis=0)
    forward = trace.lin_vel[last, :, 0].mean(axis=0)
    still = ((np.linalg.norm(trace.velocity[last, :, :2], axis=-1) < RECOVERY_SPEED).all(axis=0)
             & (trace.tilt_deg[last] < RECOVERY_TILT_DEG).all(axis=0))
    return alive & np.where(command_mps > 0, at_gait(forward, command_mps), still)


def _share(mask: np.ndarray) -> tuple[float, float, float]:
    """Share of True in `mask` with its 95% Wilson interval (NaN, NaN, NaN when empty)."""
    tests = int(np.size(mask))
    if tests == 0:
        return math.nan, math.nan, math.nan
    passed = int(np.count_nonzero(mask))
    low, high = (round(bound, 12) for bound in wilson_interval(passed, tests))  # no 1e-18 for 0
    return passed / tests, low, high


def _share_keys(prefix: str, mask: np.ndarray) -> dict[str, float]:
    """{prefix: share, prefix_low: Wilson lower bound} of `mask`."""
    share, low, _ = _share(mask)
    return {prefix: share, f"{prefix}_low": low}


def recovery_ok(trace: Trace) -> np.ndarray:
    """(T, N) bool: the robot is standing balanced at this step (see RECOVERY_* constants)."""
    speed_xy = np.linalg.norm(trace.velocity[..., :2], axis=-1)
    feet_down = trace.foot_contact[trace.substeps - 1::trace.substeps].sum(axis=-1)
    return (trace.alive & (speed_xy < RECOVERY_SPEED) & (np.abs(trace.velocity[..., 2]) < RECOVERY_SPEED)
            & (trace.tilt_deg < RECOVERY_TILT_DEG) & (feet_down >= RECOVERY_MIN_CONTACTS))


def add_roll_rate(sim: A1Batch, rate: np.ndarray, mask: np.ndarray, pivot: str = "feet") -> None:
    """Add `rate` (k,) rad/s to the roll rate (about the trunk's forward axis; + rolls the left
    side up) of the envs in `mask` (an angular impulse), and refresh the observations.

    pivot "trunk": the robot turns about its trunk's centre (only the angular velocity
    changes; the planted feet, driven into the ground, stop nearly all of it). pivot "feet":
    it turns about the line through its low-side feet (the right feet for + rate), which keep
    their velocity: the trunk's velocity changes too, by rate x (trunk - pivot), as under a
    kick at the side of the trunk that tips the robot over its feet. MuJoCo's free joint keeps
    the angular velocity in the body frame: qvel[3] is the roll rate."""
    idx = np.flatnonzero(mask)
    rate = np.asarray(rate, dtype=float)
    if pivot == "feet":
        feet = sim.sensors()[idx, -1, a1.SENSOR_SLICES["foot_pos"]].reshape(len(idx), len(LEGS), 3)  # trunk frame
        right, left = [LEGS.index("FR"), LEGS.index("RR")], [LEGS.index("FL"), LEGS.index("RL")]
        low = np.where((rate > 0)[:, None], right, left)
        pivot_point = np.take_along_axis(feet, low[:, :, None], axis=1).mean(axis=1)
        omega = np.zeros((len(idx), 3))
        omega[:, 0] = rate
        delta = np.einsum("nij,nj->ni", quat_to_rotmat(sim.qpos[idx, 3:7]), np.cross(omega, -pivot_point))
        sim.add_trunk_velocity(delta, mask)  # the env's push, world frame
    elif pivot != "trunk":
        raise ValueError(f"roll pivot must be 'feet' or 'trunk', got {pivot!r}")
    sim.qvel[idx, 3] += rate
    sim.refresh_observation()


@dataclass(frozen=True)
class _Robots:
    """The disturbance of every robot of the batch (arrays of N)."""

    kind: np.ndarray  # "push", "force" or "roll"
    gait: np.ndarray  # a key of GAIT_SPEEDS
    magnitude: np.ndarray  # m/s (push), N (force), rad/s (roll, signed)
    direction: np.ndarray  # index into PUSH_DIRECTIONS (-1: roll)


def _disturbed_robots(gaits: Sequence[str], push_speeds: Sequence[float], force_n: float, envs_per_case: int,
                      roll_rates: Sequence[float], rng: np.random.Generator) -> _Robots:
    """Pushes: envs_per_case robots per gait, size and direction; force: envs_per_case per
    direction, standing; roll impulses: as many robots per gait as one push size has, half
    rolled each way, rates uniform in `roll_rates`."""
    directions = len(PUSH_DIRECTIONS)
    rows = [("push", g, v, d) for g in gaits for v in push_speeds for d in range(directions) for _ in range(envs_per_case)]
    if force_n > 0:
        rows += [("force", "stand", force_n, d) for d in range(directions) for _ in range(envs_per_case)]
    rows += [("roll", g, 0.0, -1) for g in gaits for _ in range(directions * envs_per_case)] if len(roll_rates) else []
    if not rows:
        raise ValueError("no disturbance to run: give push sizes and gaits, a force or roll rates")
    kind, gait, magnitude, direction = (np.array(column) for column in zip(*rows))
    magnitude = magnitude.astype(float)
    roll = kind == "roll"
    sign = np.where(np.arange(int(roll.sum())) % 2 == 0, 1.0, -1.0)
    magnitude[roll] = sign * rng.uniform(min(roll_rates or (0,)), max(roll_rates or (0,)), size=int(roll.sum()))
    return _Robots(kind, gait, magnitude, direction.astype(int))


def anti_disturbance(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs_per_case: int = 4,
                     push_speeds: Sequence[float] = PUSH_SPEEDS, gaits: Sequence[str] = tuple(GAIT_SPEEDS),
                     force_n: float = PUSH_FORCE_N, force_s: float = PUSH_FORCE_S,
                     roll_rates: Sequence[float] = ROLL_IMPULSE_RATES, roll_pivot: str = "feet",
                     observe_s: float = DISTURBANCE_OBSERVE_S,
                     accelerate_s: float = ACCELERATE_S, window_s: float = DISTURBANCE_WINDOW_S,
                     settle_s: float = SETTLE_S) -> ExperimentResult:
    """Movie S4: instant pushes in 8 directions while standing, trotting and running, roll
    impulses, and a steady push while standing; survival (Wilson intervals) and recovery."""
    gaits = tuple(gaits)
    if unknown := [g for g in gaits if g not in GAIT_SPEEDS]:
        raise ValueError(f"unknown gaits {unknown}; gaits are {', '.join(GAIT_SPEEDS)}")
    push_speeds = tuple(float(v) for v in push_speeds)
    draws = seeded_rng(seed, "disturbance_directions", 1)
    robots = _disturbed_robots(gaits, push_speeds, force_n, envs_per_case, tuple(roll_rates), draws)
    kind, gait, magnitude, direction = robots.kind, robots.gait, robots.magnitude, robots.direction
    n = len(kind)
    is_push, is_force, is_roll = kind == "push", kind == "force", kind == "roll"
    target_vx = np.array([GAIT_SPEEDS[g] for g in gait])
    heading = 2 * np.pi * np.maximum(direction, 0) / len(PUSH_DIRECTIONS)  # from the robot's heading
    rollout = Rollout(controller, env_cfg, n, seed, external_forces=True,
                      duration_s=settle_s + accelerate_s + window_s + force_s + observe_s)
    settle = _settle(rollout, settle_s)
    sim = rollout.sim
    ramp, accelerate, window = (rollout.steps_for(s) for s in (COMMAND_RAMP_S, accelerate_s, window_s))
    force_steps, observe = rollout.steps_for(force_s) if is_force.any() else 0, rollout.steps_for(observe_s)
    begin = _draw_steps(draws, accelerate, window, n)  # each robot's disturbance step (after the command's start)
    force_world = np.zeros((n, 3))
    for k in range(accelerate + window + force_steps + observe):
        if k <= ramp:
            rollout.set_command(_ramped_commands(target_vx, k, ramp))
        due = begin == k
        if due.any():
            angle = sim.trunk_yaw() + heading
            unit = np.stack([np.cos(angle), np.sin(angle), np.zeros(n)], axis=1)
            if (push := due & is_push).any():
                sim.add_trunk_velocity(magnitude[push, None] * unit[push, :2], push)  # the env's push
            if (roll := due & is_roll).any():
                add_roll_rate(sim, magnitude[roll], roll, roll_pivot)
            force_world[due & is_force] = magnitude[due & is_force, None] * unit[due & is_force]
        pushing = is_force & (k >= begin) & (k < begin + force_steps)
        sim.trunk_force[:] = np.where(pushing[:, None], force_world, 0.0)
        rollout.step()
    trace = rollout.trace()
    rollout.close()

    dt = trace.dt
    start = settle + begin  # trace index of the first state after each disturbance began
    end = start + np.where(is_force, force_steps, 0)  # ... after it ended
    index = np.arange(trace.steps)[:, None]
    hold = max(1, int(round(RECOVERY_HOLD_S / dt)))
    first = first_sustained(recovery_ok(trace) & (index >= end), hold)
    standing = gait == "stand"
    recovery_s = np.where((first >= 0) & trace.survived & standing, (first - end + 1) * dt, np.nan)
    max_tilt = _masked_max(trace.tilt_deg, trace.alive & (index >= start))
    survived = trace.survived
    before = rollout.steps_for(BEFORE_PUSH_S)
    forward_before = _aligned(trace.lin_vel[..., 0], start - before, before).mean(axis=0)
    forward_before = np.where(_aligned(trace.alive, start - 1, 1)[0], forward_before, np.nan)
    pushed = _aligned(trace.lin_vel[..., :2], start, 1)[0] - _aligned(trace.lin_vel[..., :2], start - 1, 1)[0]
    # passed at a moving gait: at it before the push, never fell, at it again at the end
    passed = survived & at_gait(forward_before, target_vx) & resumed(trace, target_vx)
    upto = is_push & (magnitude <= PUSH_TARGET_UPTO_MPS + 1e-9)
    left, right = (direction == PUSH_DIRECTIONS.index(side) for side in ("left", "right"))

    # survival per gait, size and direction, each with its Wilson interval
    directions = len(PUSH_DIRECTIONS)
    cells = np.full((3, len(gaits), len(push_speeds), directions), np.nan)  # share, low, high
    tests = np.zeros((len(gaits), len(push_speeds), directions), dtype=int)
    for gi, g in enumerate(gaits):
        for mi, v in enumerate(push_speeds):
            for d in range(directions):
                cell = is_push & (gait == g) & (magnitude == v) & (direction == d)
                cells[:, gi, mi, d] = _share(survived[cell])
                tests[gi, mi, d] = cell.sum()
    by_size = np.array([[_share(survived[is_push & (gait == g) & (magnitude == v)]) for v in push_speeds]
                        for g in gaits]).reshape(len(gaits), len(push_speeds), 3).transpose(2, 0, 1)  # (3, gaits, sizes)
    by_direction = np.array([[_share(survived[upto & (gait == g) & (direction == d)]) for d in range(directions)]
                             for g in gaits]).reshape(len(gaits), directions, 3).transpose(2, 0, 1)  # (3, gaits, dirs)

    def push_row(v: float) -> dict:
        size = is_push & (magnitude == v)
        here = size & standing
        row = {"case": f"push {v:g} m/s"}
        row.update(zip(("survived", "survived_low", "survived_high"), _share(survived[here])))
        row.update({"recovered": _fraction(np.isfinite(recovery_s[here])), "recovery_time_s": _median(recovery_s[here]),
                    "max_tilt_deg": _median(max_tilt[here])})
        for g in ("trot", "run"):
            row.update(zip((f"{g}_survived", f"{g}_low", f"{g}_high"), _share(survived[size & (gait == g)])))
            row[f"{g}_passed"] = _fraction(passed[size & (gait == g)])
        row["left_survived"] = _fraction(survived[size & left])
        row["right_survived"] = _fraction(survived[size & right])
        per_direction = [_fraction(survived[size & (direction == d)]) for d in range(directions)]
        if np.isfinite(per_direction).any():
            weakest = int(np.nanargmin(per_direction))
            row.update(weakest_direction=PUSH_DIRECTIONS[weakest], weakest_direction_survived=per_direction[weakest])
        return row

    force_label = f"force {force_n:g} N for {force_s:g} s"
    groups = [push_row(v) for v in push_speeds]
    if is_force.any():
        row = {"case": force_label}
        row.update(zip(("survived", "survived_low", "survived_high"), _share(survived[is_force])))
        row.update({"recovered": _fraction(np.isfinite(recovery_s[is_force])),
                    "recovery_time_s": _median(recovery_s[is_force]), "max_tilt_deg": _median(max_tilt[is_force]),
                    "left_survived": _fraction(survived[is_force & left]),
                    "right_survived": _fraction(survived[is_force & right])})
        groups.append(row)

    trot_upto = upto & (gait == "trot")
    trot_by_direction = [_fraction(survived[trot_upto & (direction == d)]) for d in range(directions)]
    summary = {
        "push_survival": _fraction(survived[upto & standing]),
        "push_survival_low": _share(survived[upto & standing])[1],
        "push_recovery_time_median_s": _median(recovery_s[upto & standing]),
        "force_survival": _fraction(survived[is_force]),
        **_share_keys("trot_push_survival_upto_2mps", survived[trot_upto]),
        **_share_keys("trot_push_passed_upto_2mps", passed[trot_upto]),
        "trot_push_weakest_direction_survival": float(np.nanmin(trot_by_direction)) if trot_upto.any() else math.nan,
        **_share_keys("run_push_survival_upto_2mps", survived[upto & (gait == "run")]),
        **_share_keys("run_push_passed_upto_2mps", passed[upto & (gait == "run")]),
        "trotting_before_push": _fraction(at_gait(forward_before, target_vx)[is_push & (gait == "trot")]),
        "trotting_after_push": _fraction(resumed(trace, target_vx)[is_push & (gait == "trot")]),
        **_share_keys("push_survival_left", survived[upto & left]),
        **_share_keys("push_survival_right", survived[upto & right]),
        "push_survival_above_2mps": _fraction(survived[is_push & ~upto]),
        "trot_speed_before_push_mps": _median(forward_before[is_push & (gait == "trot")]),
        "run_speed_before_push_mps": _median(forward_before[is_push & (gait == "run")]),
        **_share_keys("roll_impulse_survival", survived[is_roll]),
        **{f"roll_impulse_survival_{g}": _fraction(survived[is_roll & (gait == g)]) for g in gaits},
        "roll_impulse_max_tilt_median_deg": _median(max_tilt[is_roll]),
    }

    # the plot's series: standing robots' tilt and speed from just before their disturbance
    cases = [(f"push {v:g} m/s", is_push & standing & (magnitude == v)) for v in push_speeds]
    cases += [(force_label, is_force)] if is_force.any() else []
    cases += [("roll impulse, standing", is_roll & standing)] if (is_roll & standing).any() else []
    length = observe + 1
    tilt = _aligned(trace.tilt_deg, start - 1, length)
    speed = _aligned(np.linalg.norm(trace.velocity[..., :2], axis=-1), start - 1, length)
    alive = _aligned(trace.alive, start - 1, length)

    def median_of(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return _nanmedian_rows(np.where(alive[:, mask], values[:, mask], np.nan))

    logged = []  # representative robots: the strongest standing push, the strongest trot push up to 2 m/s, ...
    for mask, label in ((is_push & standing & (magnitude == max(push_speeds, default=0)), "stand_push"),
                        (trot_upto & (magnitude == magnitude[trot_upto].max(initial=0)), "trot_push"),
                        (is_roll & (gait == "trot"), "trot_roll"), (is_force, "force")):
        if mask.any():
            i = int(np.flatnonzero(mask)[0])
            size = f"{abs(magnitude[i]):.3g}"
            logged.append(trace.episode(i, f"disturbance/{label}_{size}"))
    roll_lo, roll_hi = (min(roll_rates), max(roll_rates)) if len(roll_rates) else (math.nan, math.nan)
    return DISTURBANCE.result(
        definitions=(f"Gaits: stand (zero command), trot ({GAIT_SPEEDS['trot']:g} m/s forward) and run "
                     f"({GAIT_SPEEDS['run']:g} m/s); the command rises from zero over {COMMAND_RAMP_S:g} s. Each robot "
                     f"gets one disturbance at its own moment, drawn uniformly in the {window_s:g} s window that starts "
                     f"{accelerate_s:g} s after the command (so at a random gait phase), and is watched for "
                     f"{observe_s:g} s after it. Push: the trunk's horizontal velocity changes instantly by the given "
                     f"size, in one of 8 directions every 45 deg from the robot's heading ({', '.join(PUSH_DIRECTIONS)}; "
                     f"left = the robot's +y); {envs_per_case} robots per gait, size and direction. Training pushes are "
                     "uniform per axis in +-1 m/s (up to 1.41 m/s), so 0.5 and 1 m/s pushes lie inside them. Roll "
                     f"impulse: the roll rate about the trunk's forward axis changes instantly by {roll_lo:g}-{roll_hi:g} "
                     f"rad/s (uniform), half of the robots each way, {len(PUSH_DIRECTIONS) * envs_per_case} per gait, "
                     + ("pivoting on the low-side feet (the trunk's velocity changes with it, as under a kick at its "
                        "side; turned about the trunk's centre instead, the planted feet absorb nearly all of it). "
                        if roll_pivot == "feet" else "about the trunk's centre (only the angular velocity changes). ")
                     + f"Force: a steady horizontal {force_n:g} N at the trunk for {force_s:g} s, standing, "
                     f"{envs_per_case} robots per direction. Survived: never fell during the whole rollout (a fall "
                     "before the push counts as a failure); shares come with 95% Wilson intervals (low, high). "
                     f"Headline push shares count the sizes up to {PUSH_TARGET_UPTO_MPS:g} m/s in all 8 directions: "
                     "push_survival standing, trot_/run_push_survival_upto_2mps at the trot and the run, "
                     "push_survival_left/right the pushes to the robot's left / right over all gaits. *Passed* at "
                     "the trot or the run (trot_/run_push_passed_upto_2mps): the robot was at its gait before the push "
                     f"(mean forward speed over the {BEFORE_PUSH_S:g} s before it within {GAIT_TOLERANCE:.0%} of the "
                     f"command), never fell, and is at it again over the last {RESUME_S:g} s watched (the same band): a "
                     "robot that stands when told to trot survives pushes but passes none; target "
                     f"trot_push_passed_upto_2mps >= {TROT_PUSH_TARGET:g} (trotting_before_push / trotting_after_push: "
                     "the shares at the trot, before and at the end). Speed before push: mean body-frame forward "
                     f"velocity over the {BEFORE_PUSH_S:g} s before it (shows whether the robot was trotting). Recovered "
                     f"(standing robots): after the disturbance ends the trunk's horizontal and vertical speeds stay "
                     f"below {RECOVERY_SPEED:g} m/s, its tilt below {RECOVERY_TILT_DEG:g} deg and at least "
                     f"{RECOVERY_MIN_CONTACTS} feet on the ground for {RECOVERY_HOLD_S:g} s; recovery time: from the end "
                     "of the disturbance to the start of that period. Max tilt: largest tilt after the disturbance "
                     "began, before any fall. push_survival_above_2mps: the larger pushes, all gaits; "
                     "trot_push_weakest_direction_survival: the lowest of the 8 directions' shares at the trot (up to "
                     f"{PUSH_TARGET_UPTO_MPS:g} m/s); roll_impulse_survival: all gaits (and per gait). Table: one row per "
                     "push size, standing columns first, then trot and run, left / right over all gaits, and the "
                     "direction with the lowest survival over all gaits. Figure: survival per size and per direction for "
                     "each gait with its interval, and every gait x size x direction cell (its interval is in the "
                     "result's series: cell_low, cell_high)."),
        summary=summary,
        groups=groups,
        series={"time_s": np.arange(length) * dt, "case_labels": np.array([label for label, _ in cases]),
                "tilt_median_deg": np.stack([median_of(tilt, mask) for _, mask in cases], 1),
                "speed_median_mps": np.stack([median_of(speed, mask) for _, mask in cases], 1),
                "gaits": np.array(gaits), "push_speeds_mps": np.array(push_speeds),
                "directions": np.array(PUSH_DIRECTIONS), "cell_survived": cells[0], "cell_low": cells[1],
                "cell_high": cells[2], "cell_tests": tests, "size_survived": by_size,
                "direction_survived_upto_2mps": by_direction,
                "roll_survived": np.array([_share(survived[is_roll & (gait == g)]) for g in gaits]).reshape(-1, 3),
                "recovery_s": recovery_s, "survived": survived, "kind": kind, "gait": gait, "magnitude": magnitude,
                "direction": direction, "disturbance_time_s": begin * dt,  # per robot; time after the command's start
                "velocity_change_body_mps": pushed},  # body-frame (forward, left) velocity over the disturbance's step
        episodes=logged,
    )


def plot_disturbance(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b, c, e) = _figure(4)
    for k, label in enumerate(s["case_labels"]):
        a.plot(s["time_s"], s["tilt_median_deg"][:, k], lw=1, label=str(label))
    a.set(xlabel="time since disturbance (s)", ylabel="tilt (deg), median of standing robots", title="attitude, standing")
    a.legend(fontsize=7)
    gaits, sizes = s["gaits"], s["push_speeds_mps"]
    for g, gait in enumerate(gaits):
        share, low, high = s["size_survived"][:, g]
        b.errorbar(sizes + 0.03 * (g - 1), share, yerr=[share - low, high - share], marker="o", ms=3, lw=1,
                   capsize=2, label=str(gait))
        share, low, high = s["direction_survived_upto_2mps"][:, g]
        x = np.arange(len(s["directions"]))
        c.errorbar(x + 0.08 * (g - 1), share, yerr=[share - low, high - share], marker="o", ms=3, lw=1, capsize=2,
                   label=str(gait))
    for ax in (b, c):
        ax.axhline(TROT_PUSH_TARGET, color="k", lw=0.8, ls="--")
        ax.set_ylim(-0.05, 1.05)
        ax.legend(fontsize=7)
    b.set(xlabel="push size (m/s)", ylabel="survived (95% Wilson interval)", title="pushes, all directions")
    c.set_xticks(np.arange(len(s["directions"])), [str(d) for d in s["directions"]], rotation=45, fontsize=7)
    c.set(ylabel="survived", title=f"pushes up to {PUSH_TARGET_UPTO_MPS:g} m/s, by direction")
    cells = s["cell_survived"].reshape(-1, len(s["directions"]))  # rows: gait-major, then size
    e.imshow(cells, vmin=0.0, vmax=1.0, cmap="RdYlGn", aspect="auto")
    for (row, col), value in np.ndenumerate(cells):
        if np.isfinite(value):
            e.text(col, row, f"{value:.2f}", ha="center", va="center", fontsize=5)
    e.set_xticks(np.arange(len(s["directions"])), [str(d) for d in s["directions"]], rotation=45, fontsize=7)
    e.set_yticks(np.arange(len(cells)), [f"{g} {v:g}" for g in gaits for v in sizes], fontsize=6)
    e.set(title="survived per gait, size (m/s) and direction")
    e.grid(False)
    return _save(fig, out_dir, r.name)


DISTURBANCE = Experiment(
    name="disturbance", title="Movie S4: anti-disturbance",
    paper=("Movie S4: at zero command the robot keeps its balance under continuous forces from different directions "
           "and under instantaneous impacts (kicks), and recovers from more than 45 degrees of roll with three feet "
           "in the air (Fig. 4A); the paper gives no sizes, directions or moments of its pushes, and shows none "
           "while the robot moves (Movie S1 only says it regains its balance when close to falling while running)."),
    easier=("Here the pushes are instant velocity changes of set sizes in 8 set directions, on the nominal model, and "
            "the roll impulse is a set roll-rate change: a kick on the real robot lasts a while, is of unknown size "
            "and hits an uncertain model. Harder than the paper: pushes also while trotting at 1.5 m/s and running "
            "at 3.5 m/s, and pushes up to 2.5 m/s, beyond the training pushes (up to 1.41 m/s)."),
    run=anti_disturbance, plot=plot_disturbance,
)


# ============================================================================ Movie S4, the drop
DROP_WALK_S = 2.0  # s walking at the command before the lift
DROP_SPEED = 1.0  # m/s forward command of the walking cases
DROP_AFTER_S = 2.0  # forward speed is averaged over this long after recovery
DROP_OBSERVE_S = 5.0  # s watched after the release
DROP_WALKS_ON = 0.5  # "goes on walking": mean forward speed after landing >= this share of the command
DROP_TILT_DEG = 10.0  # the feet-height case is released with roll and pitch each uniform in +- this


@dataclass(frozen=True)
class _Drop:
    label: str
    command_mps: float
    trunk_height_m: float
    release_tilt_deg: float = 0.0  # > 0: at the release, random roll and pitch in +- this, lowest foot at the lift height


def _drop_cases(lift_height: float, speed: float, tilt: float) -> list[_Drop]:
    feet_at = lift_height + a1.STANDING_HEIGHT  # trunk height with the (hanging) feet at lift_height
    return [
        _Drop(f"walking {speed:g} m/s, trunk held at {lift_height:g} m (paper)", speed, lift_height),
        _Drop(f"walking {speed:g} m/s, feet held {lift_height:g} m up, released tilted up to {tilt:g} deg", speed,
              feet_at, tilt),
        _Drop(f"zero command, trunk held at {lift_height:g} m", 0.0, lift_height),
    ]


def drop_test(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs_per_case: int = 8,
              lift_height: float = LIFT_HEIGHT, lift_s: float = LIFT_S, speed: float = DROP_SPEED,
              walk_s: float = DROP_WALK_S, observe_s: float = DROP_OBSERVE_S, after_s: float = DROP_AFTER_S,
              release_tilt_deg: float = DROP_TILT_DEG, settle_s: float = SETTLE_S) -> ExperimentResult:
    """Movie S4's drop: a robot walking forward is lifted, held in the air, released, and
    must go on walking (from the paper's trunk height, and with the feet at the lift height
    and a random tilt at the release); and the same at zero command."""
    cases = _drop_cases(lift_height, speed, release_tilt_deg)
    n = len(cases) * envs_per_case
    case_of = np.repeat(np.arange(len(cases)), envs_per_case)
    command_vx = np.array([cases[c].command_mps for c in case_of])
    height = np.array([cases[c].trunk_height_m for c in case_of])
    rollout = Rollout(controller, env_cfg, n, seed, duration_s=settle_s + walk_s + lift_s + observe_s)
    settle = _settle(rollout, settle_s)
    sim = rollout.sim
    rollout.set_command(_commands(command_vx, n))
    walk, held = rollout.steps_for(walk_s), rollout.steps_for(lift_s)
    for _ in range(walk):
        rollout.step()
    everyone = np.ones(n, dtype=bool)
    lift_xy, lift_yaw = sim.qpos[:, :2].copy(), sim.trunk_yaw()
    for _ in range(held):
        sim.hold_trunk(everyone, lift_xy, height, lift_yaw)
        rollout.step()
    tilt_limit = np.array([cases[c].release_tilt_deg for c in case_of])
    tilted = np.flatnonzero(tilt_limit > 0)
    release_tilt = np.zeros(n)
    if tilted.size:  # turned about the trunk's centre, then lowered or raised: the lowest foot at lift_height
        roll, pitch = np.radians(seeded_rng(seed, "disturbance_directions", 4).uniform(-1.0, 1.0, (2, tilted.size))
                                 * tilt_limit[tilted])
        sim.qpos[tilted] = set_attitude(sim.model, sim.qpos[tilted], lift_yaw[tilted], roll, pitch, lift_height)[0]
        sim.refresh_observation()
        release_tilt[tilted] = np.degrees(np.arccos(np.cos(roll) * np.cos(pitch)))
    for _ in range(rollout.steps_for(observe_s)):
        rollout.step()
    trace = rollout.trace()
    rollout.close()

    release = settle + walk + held  # first trace index after the release
    alive_at_lift = trace.alive[settle + walk - 1]  # a robot that fell while walking is not dropped
    upright = (trace.alive & (trace.tilt_deg < RECOVERY_TILT_DEG) & (np.abs(trace.velocity[..., 2]) < RECOVERY_SPEED)
               & (trace.foot_contact[trace.substeps - 1::trace.substeps].sum(axis=-1) >= RECOVERY_MIN_CONTACTS))
    hold = max(1, int(round(RECOVERY_HOLD_S / trace.dt)))
    first = first_sustained(upright[release:], hold)
    recovered = (first >= 0) & trace.survived
    recovery_s = np.where(recovered, (first + 1) * trace.dt, np.nan)
    after = rollout.steps_for(after_s)
    forward = np.full(n, np.nan)
    for i in np.flatnonzero(recovered):
        a = release + first[i]
        window = trace.lin_vel[a:min(a + after, trace.steps), i, 0]
        forward[i] = window.mean() if window.size else np.nan
    walks_on = np.isfinite(forward) & (forward >= DROP_WALKS_ON * command_vx) & (command_vx > 0)
    held_contacts = trace.foot_contact[trace.physics_window(settle + walk, release)].any(axis=(0, 2))
    groups_idx = _group_slices(len(cases), envs_per_case)
    groups = [{"case": cases[c].label, "walking_before_lift": _fraction(alive_at_lift[g]),
               "survived": _fraction(trace.survived[g]), "recovered": _fraction(recovered[g]),
               "recovery_time_s": _median(recovery_s[g]), "forward_speed_after_landing_mps": _mean(forward[g]),
               "walks_on": _fraction(walks_on[g]) if cases[c].command_mps > 0 else math.nan,
               "feet_touching_ground_while_held": _fraction(held_contacts[g]),
               "survived_low": _share(trace.survived[g])[1], "release_tilt_deg_max": float(release_tilt[g].max())}
              for c, g in enumerate(groups_idx)]
    paper_case = groups_idx[0]
    feet_case = groups_idx[1]
    zero_case = groups_idx[2]
    feet = f"drop_feet_{lift_height:g}m"
    time = trace.time[settle - 1:] - trace.time[settle - 1]
    return DROP.result(
        definitions=(f"{envs_per_case} robots per case. The robots walk at the command for {walk_s:g} s, are held still "
                     f"and upright for {lift_s:g} s (trunk at the case's height, legs free, command unchanged), then "
                     f"released and watched for {observe_s:g} s. Recovered: tilt below {RECOVERY_TILT_DEG:g} deg, vertical "
                     f"speed below {RECOVERY_SPEED:g} m/s and at least {RECOVERY_MIN_CONTACTS} feet on the ground for "
                     f"{RECOVERY_HOLD_S:g} s; recovery time from the release. Forward speed after landing: mean "
                     f"body-frame forward velocity over the {after_s:g} s after recovery. Walks on: that speed is at "
                     f"least {DROP_WALKS_ON:.0%} of the command. 'Trunk held at {lift_height:g} m' is the paper's "
                     f"reading (feet about {lift_height - a1.STANDING_HEIGHT:.2f} m up); 'feet held {lift_height:g} m up' "
                     f"drops from the stricter height: held upright with the trunk at {lift_height:g} + "
                     f"{a1.STANDING_HEIGHT:g} m, then at the release turned about the trunk's centre to a random roll "
                     f"and pitch (each uniform in +-{release_tilt_deg:g} deg) and moved vertically so that the lowest "
                     f"foot's bottom is {lift_height:g} m above the ground ({feet}_* keys; drop_feet_height_survival is "
                     f"the same case). _low: 95% Wilson lower bound."),
        summary={
            "drop_survival": _fraction(trace.survived[paper_case]),
            "drop_survival_low": _share(trace.survived[paper_case])[1],
            "drop_recovery_time_median_s": _median(recovery_s[paper_case]),
            "drop_forward_speed_after_landing_mps": _mean(forward[paper_case]),
            "drop_walks_on": _fraction(walks_on[paper_case]),
            "drop_walks_on_low": _share(walks_on[paper_case])[1],
            "drop_feet_height_survival": _fraction(trace.survived[feet_case]),
            **_share_keys(f"{feet}_survival", trace.survived[feet_case]),
            **_share_keys(f"{feet}_walks_on", walks_on[feet_case]),
            f"{feet}_recovery_time_median_s": _median(recovery_s[feet_case]),
            f"{feet}_forward_speed_after_landing_mps": _mean(forward[feet_case]),
            "drop_zero_command_survival": _fraction(trace.survived[zero_case]),
            "drop_zero_command_recovery_time_median_s": _median(recovery_s[zero_case]),
            "feet_touching_ground_while_held": _fraction(held_contacts),
        },
        groups=groups,
        series={"time_s": time, "case_labels": np.array([c.label for c in cases]),
                "height_m": trace.position[settle - 1:, :, 2], "release_s": np.array((walk + held) * trace.dt),
                "forward_median_mps": np.stack([_nanmedian_rows(np.where(trace.alive[settle - 1:, g], trace.lin_vel[settle - 1:, g, 0], np.nan))
                                                for g in groups_idx], 1)},
        episodes=[trace.episode(g.start, f"drop/case{c}") for c, g in enumerate(groups_idx)],
    )


def plot_drop(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b) = _figure(2)
    per_case = s["height_m"].shape[1] // max(len(s["case_labels"]), 1)
    for k, label in enumerate(s["case_labels"]):
        a.plot(s["time_s"], s["height_m"][:, k * per_case], color=f"C{k}", lw=1, label=str(label))
        b.plot(s["time_s"], s["forward_median_mps"][:, k], color=f"C{k}", lw=1, label=str(label))
    for ax in (a, b):
        ax.axvline(float(s["release_s"]), color="k", lw=1, ls="--")
    a.set(xlabel="time since the walk began (s)", ylabel="trunk height (m), first robot", title="lift, hold, drop")
    b.set(xlabel="time since the walk began (s)", ylabel="forward speed (m/s), median", title="walking on after landing")
    a.legend(fontsize=7)
    return _save(fig, out_dir, r.name)


DROP = Experiment(
    name="drop", title="Movie S4: lifted while walking, dropped from 70 cm",
    paper=("A robot walking forward is lifted, held in the air with its legs under control, and dropped from 70 cm; "
           "it lands and continues to move forward stably."),
    easier=("The paper's robot is lifted by hand and may swing; here it is held perfectly still and upright (the "
            "feet-height case is tilted by up to 10 deg per axis only at the release), on the nominal model. The paper "
            "does not say what is 70 cm up: the trunk (the paper case, the feet fall ~0.43 m) or the feet (harder)."),
    run=drop_test, plot=plot_drop,
)


# ============================================================================ Movie S4, Fig. 4A: roll recovery
ROLL_START_DEG = (45.0, 50.0)  # roll at the start, uniform in this range, half of the robots to each side ...
ROLL_PITCH_DEG = 10.0  # ... pitched this much toward one low-side foot, so that it alone touches the ground
ROLL_TOUCH_DEPTH = 0.001  # m: that foot starts this deep in the ground (a MuJoCo contact from the first step)
ROLL_GAITS = ("stand", "trot")  # set from standing at zero command (the paper's case) and mid-trot
ROLL_RECOVERED_DEG = RECOVERY_TILT_DEG  # recovered: tilt below this for RECOVERY_HOLD_S, from a moment ...
ROLL_WITHIN_S = 1.5  # ... within this long of the start; no fall while watched; and `resumed` at the end
ROLL_OBSERVE_S = 3.0  # s watched after the start
ROLL_RECOVERY_TARGET = 0.9  # target: roll_recovery >= this


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of quaternions (..., 4), w first."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def _attitude_quat(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(N, 4) trunk orientations: heading `yaw`, then `pitch` about the trunk's y axis (+ nose
    down), then `roll` about its forward axis (+ left side up)."""
    def about(axis: int, angle: np.ndarray) -> np.ndarray:
        q = np.zeros((len(angle), 4))
        q[:, 0], q[:, 1 + axis] = np.cos(angle / 2), np.sin(angle / 2)
        return q
    yaw, pitch, roll = (np.asarray(v, dtype=float) for v in (yaw, pitch, roll))
    return _quat_mul(_quat_mul(about(2, yaw), about(1, pitch)), about(0, roll))


def _foot_geoms(model: mujoco.MjModel) -> np.ndarray:
    return np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot") for leg in LEGS])


def set_attitude(model: mujoco.MjModel, qpos: np.ndarray, yaw: np.ndarray, roll: np.ndarray, pitch: np.ndarray,
                 foot_bottom: float) -> tuple[np.ndarray, np.ndarray]:
    """Robots `qpos` (k, 19) turned about the trunk's centre to (yaw, pitch, roll) (see
    `_attitude_quat`), joints and horizontal position kept, and moved vertically so that the
    bottom of the lowest foot is `foot_bottom` above flat ground at z = 0 (negative: in it).
    Returns the new qpos and (k,) the height of the second lowest foot above the lowest."""
    out = np.array(qpos, dtype=float, copy=True)
    out[:, 3:7] = _attitude_quat(yaw, pitch, roll)
    data = mujoco.MjData(model)
    feet = _foot_geoms(model)
    gap = np.zeros(len(out))
    for i in range(len(out)):  # forward kinematics of each robot (a few microseconds each)
        data.qpos[:] = out[i]
        mujoco.mj_kinematics(model, data)
        z = np.sort(data.geom_xpos[feet, 2])
        out[i, 2] += foot_bottom + a1.FOOT_RADIUS - z[0]
        gap[i] = z[1] - z[0]
    return out, gap


def ground_contacts(model: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo's contacts of robots `qpos` (k, 19) at rest: (k, 4) which feet touch the ground
    (LEGS order) and (k,) how many other robot geoms (trunk, hips, legs) touch it."""
    data = mujoco.MjData(model)
    feet = _foot_geoms(model)
    touching = np.zeros((len(qpos), len(LEGS)), dtype=bool)
    others = np.zeros(len(qpos), dtype=int)
    for i, q in enumerate(np.asarray(qpos, dtype=float)):
        data.qpos[:], data.qvel[:] = q, 0.0
        mujoco.mj_forward(model, data)
        for c in range(data.ncon):
            pair = (data.contact[c].geom1, data.contact[c].geom2)
            robot = [g for g in pair if model.geom_bodyid[g] != 0]  # the ground belongs to the world body
            for g in robot:
                if g in feet:
                    touching[i, int(np.flatnonzero(feet == g)[0])] = True
                else:
                    others[i] += 1
    return touching, others


def tilt_onto_one_foot(model: mujoco.MjModel, qpos: np.ndarray, roll: np.ndarray, pitch_deg: float = ROLL_PITCH_DEG,
                       depth: float = ROLL_TOUCH_DEPTH) -> tuple[np.ndarray, np.ndarray]:
    """Robots `qpos` (k, 19) set to roll `roll` (k,) rad with their heading and joints kept,
    pitched by +-pitch_deg (the sign that lifts the other low-side foot highest) and placed
    so that only the lowest foot touches the ground, `depth` deep: Fig. 4A's "roll tilted more
    than 45 degrees and three feet in the air". Returns the new qpos and (k,) the height of
    the second lowest foot above the touching one."""
    yaw = yaw_of(np.asarray(qpos)[:, 3:7])
    pitch = np.full(len(yaw), np.radians(pitch_deg))
    nose_down, gap_down = set_attitude(model, qpos, yaw, roll, pitch, -depth)
    nose_up, gap_up = set_attitude(model, qpos, yaw, roll, -pitch, -depth)
    down = gap_down >= gap_up
    return np.where(down[:, None], nose_down, nose_up), np.where(down, gap_down, gap_up)


def roll_recovery(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs_per_case: int = 24,
                  gaits: Sequence[str] = ROLL_GAITS, roll_deg: Sequence[float] = ROLL_START_DEG,
                  pitch_deg: float = ROLL_PITCH_DEG, within_s: float = ROLL_WITHIN_S,
                  observe_s: float = ROLL_OBSERVE_S, accelerate_s: float = ACCELERATE_S,
                  window_s: float = DISTURBANCE_WINDOW_S, settle_s: float = SETTLE_S) -> ExperimentResult:
    """Fig. 4A: robots standing or trotting are set, each at its own moment, to 45-50 deg of
    roll with one foot on the ground; recovered when the tilt falls below 10 deg within 1.5 s
    and the robot does not fall."""
    gaits = tuple(gaits)
    if unknown := [g for g in gaits if g not in GAIT_SPEEDS]:
        raise ValueError(f"unknown gaits {unknown}; gaits are {', '.join(GAIT_SPEEDS)}")
    n = len(gaits) * envs_per_case
    gait = np.repeat(np.array(gaits), envs_per_case)
    target_vx = np.array([GAIT_SPEEDS[g] for g in gait])
    draws = seeded_rng(seed, "disturbance_directions", 3)
    side = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)  # + left side up (rests on a right foot)
    roll = side * np.radians(draws.uniform(min(roll_deg), max(roll_deg), n))
    rollout = Rollout(controller, env_cfg, n, seed, duration_s=settle_s + accelerate_s + window_s + observe_s)
    settle = _settle(rollout, settle_s)
    sim = rollout.sim
    ramp, accelerate, window = (rollout.steps_for(s) for s in (COMMAND_RAMP_S, accelerate_s, window_s))
    observe = rollout.steps_for(observe_s)
    begin = _draw_steps(draws, accelerate, window, n)
    start_qpos = np.zeros((n, sim.qpos.shape[1]))
    gap = np.zeros(n)
    speed_before = np.zeros(n)
    for k in range(accelerate + window + observe):
        if k <= ramp:
            rollout.set_command(_ramped_commands(target_vx, k, ramp))
        if (due := begin == k).any():
            idx = np.flatnonzero(due)
            speed_before[idx] = _forward_speed(sim.qpos[idx], sim.qvel[idx])
            start_qpos[idx], gap[idx] = tilt_onto_one_foot(sim.model, sim.qpos[idx], roll[idx], pitch_deg)
            sim.qpos[idx] = start_qpos[idx]
            sim.qvel[idx, 2:6] = 0.0  # horizontal trunk velocity and joint motion kept; no vertical or angular
            sim.refresh_observation()
        rollout.step()
    trace = rollout.trace()
    rollout.close()

    feet_down, others = ground_contacts(sim.model, start_qpos)
    one_foot = (feet_down.sum(axis=1) == 1) & (others == 0)
    start_tilt = tilt_deg(_gravity_body(start_qpos))
    dt = trace.dt
    start = settle + begin  # trace index of the first state after the set
    within = max(1, rollout.steps_for(within_s))
    hold = max(1, int(round(RECOVERY_HOLD_S / dt)))
    index = np.arange(trace.steps)[:, None]
    first = first_sustained((trace.tilt_deg < ROLL_RECOVERED_DEG) & trace.alive & (index >= start), hold)
    upright_in_time = (first >= 0) & (first < start + within)  # upright for `hold` from a moment within `within`
    recovered = upright_in_time & trace.survived & resumed(trace, target_vx)
    recovery_s = np.where(recovered, (first - start + 1) * dt, np.nan)
    length = observe + 1
    tilt = _aligned(trace.tilt_deg, start - 1, length)
    alive = _aligned(trace.alive, start - 1, length)
    labels = {"stand": "standing, zero command", "trot": f"trotting {GAIT_SPEEDS['trot']:g} m/s",
              "run": f"running {GAIT_SPEEDS['run']:g} m/s"}
    groups = []
    for g in gaits:
        m = gait == g
        row = {"case": labels[g], "one_foot_down_at_start": _fraction(one_foot[m]),
               "start_roll_deg": _median(np.degrees(np.abs(roll[m]))), "start_tilt_deg": _median(start_tilt[m]),
               "second_foot_height_min_m": float(gap[m].min()), "forward_speed_before_mps": _median(speed_before[m])}
        row.update(zip(("recovered", "recovered_low", "recovered_high"), _share(recovered[m])))
        row.update({"recovery_time_s": _median(recovery_s[m]), "survived": _fraction(trace.survived[m]),
                    "upright_in_time": _fraction(upright_in_time[m]), "resumed": _fraction(resumed(trace, target_vx)[m])})
        groups.append(row)
    summary = {**_share_keys("roll_recovery", recovered),
               **{k: v for g in gaits for k, v in _share_keys(f"roll_recovery_{g}", recovered[gait == g]).items()},
               "roll_recovery_time_median_s": _median(recovery_s), "roll_survival": _fraction(trace.survived),
               "one_foot_down_at_start": _fraction(one_foot), "start_tilt_median_deg": _median(start_tilt)}
    return ROLL_RECOVERY.result(
        definitions=(f"{envs_per_case} robots per case. The robots stand (zero command) or trot (forward command "
                     f"rising to {GAIT_SPEEDS['trot']:g} m/s over {COMMAND_RAMP_S:g} s); each is set, at its own moment "
                     f"drawn uniformly in the {window_s:g} s window that starts {accelerate_s:g} s after the command "
                     f"(a random gait phase), to a roll uniform in {min(roll_deg):g}-{max(roll_deg):g} deg (half to "
                     f"each side), pitched {pitch_deg:g} deg toward one low-side foot and moved vertically so that only "
                     f"that foot touches the ground ({ROLL_TOUCH_DEPTH * 1000:g} mm deep; checked with MuJoCo's "
                     "contacts: one_foot_down_at_start), heading, joint angles and velocities, and the horizontal "
                     "trunk velocity kept, vertical and angular trunk velocity zero. Recovered: from a moment within "
                     f"{within_s:g} s of the start the tilt stays below {ROLL_RECOVERED_DEG:g} deg for {RECOVERY_HOLD_S:g} s "
                     f"(upright_in_time), the robot does not fall in the {observe_s:g} s watched, and over the last "
                     f"{RESUME_S:g} s it is back at its gait (resumed: trotting robots' mean forward speed within "
                     f"{GAIT_TOLERANCE:.0%} of the command; standing robots balanced, horizontal speed below "
                     f"{RECOVERY_SPEED:g} m/s and tilt below {RECOVERY_TILT_DEG:g} deg); recovery time: until the tilt "
                     "stays below the bound. Shares with 95% Wilson intervals "
                     f"(low, high); target roll_recovery >= {ROLL_RECOVERY_TARGET:g}. Second foot height: how far the "
                     "second lowest foot is above the touching one at the start (smallest over the robots)."),
        summary=summary,
        groups=groups,
        series={"time_s": np.arange(length) * dt, "case_labels": np.array([labels[g] for g in gaits]),
                "tilt_deg": np.where(alive, tilt, np.nan), "case_of": np.repeat(np.arange(len(gaits)), envs_per_case),
                "tilt_median_deg": np.stack([_nanmedian_rows(np.where(alive[:, gait == g], tilt[:, gait == g], np.nan))
                                             for g in gaits], 1),
                "recovered": np.array([_share(recovered[gait == g]) for g in gaits]).reshape(-1, 3),
                "within_s": np.array(within_s)},
        episodes=[trace.episode(int(np.flatnonzero(gait == g)[0]), f"roll_recovery/{g}") for g in gaits],
    )


def _forward_speed(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """(k,) horizontal trunk velocity along the heading, m/s."""
    yaw = yaw_of(qpos[:, 3:7])
    return np.cos(yaw) * qvel[:, 0] + np.sin(yaw) * qvel[:, 1]


def _gravity_body(qpos: np.ndarray) -> np.ndarray:
    return body_frame_quantities(qpos, np.zeros((len(qpos), 18)))["gravity"]


def plot_roll_recovery(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b) = _figure(2)
    for i, case in enumerate(s["case_of"]):
        a.plot(s["time_s"], s["tilt_deg"][:, i], color=f"C{case}", lw=0.4, alpha=0.3)
    for k, label in enumerate(s["case_labels"]):
        a.plot(s["time_s"], s["tilt_median_deg"][:, k], color=f"C{k}", lw=1.5, label=f"{label} (median)")
    a.axhline(ROLL_RECOVERED_DEG, color="k", lw=0.8, ls="--")
    a.axvline(float(s["within_s"]), color="k", lw=0.8, ls=":")
    a.set(xlabel="time since the set (s)", ylabel="tilt (deg), standing robots", title="45-50 deg roll on one foot")
    a.legend(fontsize=7)
    share, low, high = s["recovered"].T
    x = np.arange(len(s["case_labels"]))
    b.errorbar(x, share, yerr=[share - low, high - share], fmt="o", capsize=3)
    b.axhline(ROLL_RECOVERY_TARGET, color="k", lw=0.8, ls="--", label="target")
    b.set_xticks(x, [str(c) for c in s["case_labels"]], fontsize=7)
    b.set(ylim=(-0.05, 1.05), ylabel="recovered (95% Wilson interval)", title="recovered within the window")
    b.legend(fontsize=7)
    return _save(fig, out_dir, r.name)


ROLL_RECOVERY = Experiment(
    name="roll_recovery", title="Movie S4, Fig. 4A: recovery from 45-50 deg of roll on one foot",
    paper=("Fig. 4A / Movie S4: at zero command, after an instantaneous impact, \"even if the roll angle is tilted more "
           "than 45 degrees and the three feet are in the air, the robot is still able to quickly adjust its posture "
           "and maintain its balance\"; Movie S1 adds that while running it regains its balance when close to falling."),
    easier=("The paper's robot reaches that state from a kick, still rolling outward; here the state is set directly "
            "with no roll rate, on the nominal model and flat ground (easier), but also mid-trot (beyond the paper), "
            "and a recovery must be upright within 1.5 s."),
    run=roll_recovery, plot=plot_roll_recovery,
)

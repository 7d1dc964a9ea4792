"""Disturbances of Movie S4: pushes at zero command, and the drop of a walking robot."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.evaluation.controllers import Controller
from agile_cli.evaluation.experiments.protocol import SETTLE_S, _commands, _settle
from agile_cli.evaluation.experiments.result import (
    Experiment, ExperimentResult, _fraction, _group_slices, _masked_max, _mean, _median, _nanmedian_rows,
)
from agile_cli.evaluation.plots import _figure, _save
from agile_cli.evaluation.rollout import Rollout, Trace
from agile_cli.evaluation.signals import first_sustained
from agile_cli.robot import a1


# ============================================================================ Movie S4
PUSH_SPEEDS = (0.5, 1.0, 1.5, 2.0)  # m/s, impulsive horizontal velocity changes (training pushes reach 1 m/s)
PUSH_FORCE_N = 40.0  # a steady horizontal force on the trunk ...
PUSH_FORCE_S = 1.0  # ... for this long
LIFT_HEIGHT = 0.7  # m, trunk height while held (paper: falls from 70 cm)
LIFT_S = 1.0  # s held in the air
DISTURBANCE_OBSERVE_S = 4.0  # s watched after each disturbance ends
RECOVERY_SPEED = 0.3  # m/s: horizontal and vertical trunk speed below this ...
RECOVERY_TILT_DEG = 10.0  # ... and tilt below this ...
RECOVERY_MIN_CONTACTS = 2  # ... with at least this many feet on the ground ...
RECOVERY_HOLD_S = 0.5  # ... for this long without a break


@dataclass(frozen=True)
class _Disturbance:
    label: str
    kind: str  # "push" or "force"
    magnitude: float
    duration_s: float  # 0 for an impulse


def _disturbances(push_speeds: Sequence[float], force_n: float, force_s: float) -> list[_Disturbance]:
    cases = [_Disturbance(f"push {v:g} m/s", "push", float(v), 0.0) for v in push_speeds]
    cases.append(_Disturbance(f"force {force_n:g} N for {force_s:g} s", "force", force_n, force_s))
    return cases


def recovery_ok(trace: Trace) -> np.ndarray:
    """(T, N) bool: the robot is standing balanced at this step (see RECOVERY_* constants)."""
    speed_xy = np.linalg.norm(trace.velocity[..., :2], axis=-1)
    feet_down = trace.foot_contact[trace.substeps - 1::trace.substeps].sum(axis=-1)
    return (trace.alive & (speed_xy < RECOVERY_SPEED) & (np.abs(trace.velocity[..., 2]) < RECOVERY_SPEED)
            & (trace.tilt_deg < RECOVERY_TILT_DEG) & (feet_down >= RECOVERY_MIN_CONTACTS))


def anti_disturbance(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs_per_case: int = 8,
                     push_speeds: Sequence[float] = PUSH_SPEEDS, force_n: float = PUSH_FORCE_N,
                     force_s: float = PUSH_FORCE_S, observe_s: float = DISTURBANCE_OBSERVE_S,
                     settle_s: float = SETTLE_S) -> ExperimentResult:
    """Movie S4: zero command; impulsive pushes and a steady push; survival and recovery."""
    cases = _disturbances(push_speeds, force_n, force_s)
    n = len(cases) * envs_per_case
    case_of = np.repeat(np.arange(len(cases)), envs_per_case)
    kind = np.array([cases[c].kind for c in case_of])
    magnitude = np.array([cases[c].magnitude for c in case_of])
    longest = max(c.duration_s for c in cases)
    rollout = Rollout(controller, env_cfg, n, seed, duration_s=settle_s + longest + observe_s, external_forces=True)
    settle = _settle(rollout, settle_s)
    end_steps = np.array([rollout.steps_for(c.duration_s) for c in cases])  # steps after the start
    angle = seeded_rng(seed, "disturbance_directions").uniform(-np.pi, np.pi, n)  # random horizontal directions
    direction = np.stack([np.cos(angle), np.sin(angle), np.zeros(n)], axis=1)
    sim = rollout.sim
    push, force = (np.flatnonzero(kind == k) for k in ("push", "force"))
    force_steps = rollout.steps_for(force_s)
    sim.add_trunk_velocity(magnitude[push, None] * direction[push, :2], kind == "push")
    for k in range(rollout.steps_for(longest + observe_s)):
        sim.trunk_force[force] = (magnitude[force, None] * direction[force]) if k < force_steps else 0.0
        rollout.step()
    trace = rollout.trace()
    rollout.close()

    ok = recovery_ok(trace)
    hold = max(1, int(round(RECOVERY_HOLD_S / trace.dt)))
    recovery_s = np.full(n, np.nan)
    groups_idx = _group_slices(len(cases), envs_per_case)
    for c, g in enumerate(groups_idx):
        end = settle + end_steps[c]  # first trace index after the disturbance has ended
        first = first_sustained(ok[end:, g], hold)
        recovery_s[g] = np.where((first >= 0) & trace.survived[g], (first + 1) * trace.dt, np.nan)
    after = slice(settle, None)
    max_tilt = _masked_max(trace.tilt_deg[after], trace.alive[after])
    groups = [{"case": cases[c].label, "survived": _fraction(trace.survived[g]),
               "recovered": _fraction(np.isfinite(recovery_s[g])), "recovery_time_s": _median(recovery_s[g]),
               "max_tilt_deg": _median(max_tilt[g])} for c, g in enumerate(groups_idx)]
    is_push = kind == "push"
    time = trace.time[settle - 1:] - trace.time[settle - 1]
    speed = np.linalg.norm(trace.velocity[settle - 1:, :, :2], axis=-1)
    tilt = trace.tilt_deg[settle - 1:]
    alive = trace.alive[settle - 1:]
    logged = [c for c, case in enumerate(cases) if case.kind != "push"]  # the force ...
    if len(push_speeds):
        logged.insert(0, len(push_speeds) - 1)  # ... and the strongest push
    episodes = [trace.episode(groups_idx[c].start, f"disturbance/{cases[c].kind}_{cases[c].magnitude:g}") for c in logged]
    return DISTURBANCE.result(
        definitions=(f"{envs_per_case} robots per case, zero command, directions drawn uniformly at random. Push: the "
                     "trunk's horizontal velocity changes instantly by the given amount. Force: a steady horizontal "
                     "force at the trunk. Survived: never fell. Recovered: after the disturbance ends the trunk's "
                     f"horizontal and vertical speeds stay below {RECOVERY_SPEED:g} m/s, its tilt below "
                     f"{RECOVERY_TILT_DEG:g} deg and at least {RECOVERY_MIN_CONTACTS} feet on the ground for "
                     f"{RECOVERY_HOLD_S:g} s; recovery time: from the end of the disturbance to the start of that period. "
                     "Max tilt: largest tilt after the disturbance began, before any fall."),
        summary={
            "push_survival": _fraction(trace.survived[is_push]), "push_recovery_time_median_s": _median(recovery_s[is_push]),
            "force_survival": _fraction(trace.survived[force]),
        },
        groups=groups,
        series={"time_s": time, "case_labels": np.array([c.label for c in cases]),
                "tilt_median_deg": np.stack([_nanmedian_rows(np.where(alive[:, g], tilt[:, g], np.nan)) for g in groups_idx], 1),
                "speed_median_mps": np.stack([_nanmedian_rows(np.where(alive[:, g], speed[:, g], np.nan)) for g in groups_idx], 1),
                "recovery_s": recovery_s.reshape(len(cases), envs_per_case),
                "survived": trace.survived.reshape(len(cases), envs_per_case)},
        episodes=episodes,
    )


def plot_disturbance(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b) = _figure(2)
    for k, label in enumerate(s["case_labels"]):
        a.plot(s["time_s"], s["tilt_median_deg"][:, k], lw=1, label=str(label))
        b.plot(s["time_s"], s["speed_median_mps"][:, k], lw=1, label=str(label))
    a.set(xlabel="time since disturbance (s)", ylabel="tilt (deg), median of standing robots", title="attitude")
    b.set(xlabel="time since disturbance (s)", ylabel="horizontal speed (m/s)", title="trunk speed")
    a.legend(fontsize=7)
    return _save(fig, out_dir, r.name)


DISTURBANCE = Experiment(
    name="disturbance", title="Movie S4: anti-disturbance",
    paper=("At zero command the robot keeps its balance under continuous forces from different directions and "
           "under instantaneous impacts, recovering from more than 45 degrees of roll with three feet in the air."),
    easier=("The paper's pushes are a person's kicks of unknown size; here they are velocity changes of set size, "
            "in random horizontal directions, on the nominal model."),
    run=anti_disturbance, plot=plot_disturbance,
)


# ============================================================================ Movie S4, the drop
DROP_WALK_S = 2.0  # s walking at the command before the lift
DROP_SPEED = 1.0  # m/s forward command of the walking cases
DROP_AFTER_S = 2.0  # forward speed is averaged over this long after recovery
DROP_OBSERVE_S = 5.0  # s watched after the release
DROP_WALKS_ON = 0.5  # "goes on walking": mean forward speed after landing >= this share of the command


@dataclass(frozen=True)
class _Drop:
    label: str
    command_mps: float
    trunk_height_m: float


def _drop_cases(lift_height: float, speed: float) -> list[_Drop]:
    feet_at = lift_height + a1.STANDING_HEIGHT  # trunk height with the (hanging) feet at lift_height
    return [
        _Drop(f"walking {speed:g} m/s, trunk held at {lift_height:g} m (paper)", speed, lift_height),
        _Drop(f"walking {speed:g} m/s, feet held {lift_height:g} m up", speed, feet_at),
        _Drop(f"zero command, trunk held at {lift_height:g} m", 0.0, lift_height),
    ]


def drop_test(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs_per_case: int = 8,
              lift_height: float = LIFT_HEIGHT, lift_s: float = LIFT_S, speed: float = DROP_SPEED,
              walk_s: float = DROP_WALK_S, observe_s: float = DROP_OBSERVE_S, after_s: float = DROP_AFTER_S,
              settle_s: float = SETTLE_S) -> ExperimentResult:
    """Movie S4's drop: a robot walking forward is lifted, held in the air, released, and
    must go on walking; and the same at zero command."""
    cases = _drop_cases(lift_height, speed)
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
               "feet_touching_ground_while_held": _fraction(held_contacts[g])}
              for c, g in enumerate(groups_idx)]
    paper_case = groups_idx[0]
    zero_case = groups_idx[2]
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
                     "drops from the stricter height."),
        summary={
            "drop_survival": _fraction(trace.survived[paper_case]),
            "drop_recovery_time_median_s": _median(recovery_s[paper_case]),
            "drop_forward_speed_after_landing_mps": _mean(forward[paper_case]),
            "drop_walks_on": _fraction(walks_on[paper_case]),
            "drop_feet_height_survival": _fraction(trace.survived[groups_idx[1]]),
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
    easier="The paper's robot is lifted by hand and may swing; here it is held perfectly still and upright.",
    run=drop_test, plot=plot_drop,
)

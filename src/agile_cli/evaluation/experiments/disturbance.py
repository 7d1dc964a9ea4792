"""Disturbances of Movie S4: pushes (standing, trotting, running), roll impulses and a steady
force. The drop is in drop.py, the recovery from 45-50 degrees of roll in roll.py,
what the three share (gaits, recovery) in recovery.py.

Random numbers: the streams of `env.seeding` are fixed, so the disturbance experiments draw
from sub-streams of "disturbance_directions" (its number is unchanged): path 1 the push
moments and roll-impulse rates (here), 3 the roll-recovery starts, 4 the drop's release tilts.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.env.state_edits import add_roll_rate, add_trunk_velocity
from agile_cli.control.batched import Controller
from agile_cli.evaluation.experiments.protocol import (
    SETTLE_S, aligned_windows, draw_steps, ramped_commands, settle_at_zero,
)
from agile_cli.evaluation.experiments.recovery import (
    ACCELERATE_S, COMMAND_RAMP_S, DISTURBANCE_WINDOW_S, GAIT_SPEEDS, GAIT_TOLERANCE, RECOVERY_HOLD_S,
    RECOVERY_MIN_CONTACTS, RECOVERY_SPEED, RECOVERY_TILT_DEG, RESUME_S, at_gait, recovery_ok, resumed, wilson_share,
    wilson_share_keys,
)
from agile_cli.evaluation.experiments.result import (
    Target,
    Experiment, ExperimentResult, finite_median, fraction_true, masked_max, nanmedian_rows,
)
from agile_cli.evaluation.plots import new_figure, save_figure
from agile_cli.evaluation.rollout import Rollout
from agile_cli.evaluation.signals import first_sustained


PUSH_SPEEDS = (0.5, 1.0, 1.5, 2.0, 2.5)  # m/s, instant horizontal velocity changes. Training pushes are uniform
# per axis in +-1 m/s (`env.config.PushConfig`), up to 1.41 m/s in magnitude: 0.5 and 1.0 m/s lie inside them
PUSH_DIRECTIONS = ("front", "front-left", "left", "rear-left", "rear", "rear-right", "right", "front-right")
# ... every 45 deg counter-clockwise from the robot's heading at the push (left = +y of the robot)
PUSH_TARGET_UPTO_MPS = 2.0  # the headline push shares count the pushes up to this size
# pushes while trotting: at the gait before the push, no fall, at it again after (issue 31; was survival only)
TROT_PUSH_TARGET = Target("disturbance", "trot_push_passed_upto_2mps", low=0.9, set="skills")
PUSH_SURVIVAL_TARGET = Target("disturbance", "push_survival", low=0.9)  # standing
ROLL_IMPULSE_RATES = (4.0, 6.0)  # rad/s, roll-rate change about the trunk's forward axis, uniform in this range,
# pivoting on the low-side feet (`add_roll_rate`): a stiff zero-action robot survives 3 rad/s (14 deg of tilt) and
# topples from 4 rad/s; about the trunk's centre instead, it survives 20 rad/s with 26 deg (the feet absorb it)
PUSH_FORCE_N = 40.0  # a steady horizontal force on the trunk (standing) ...
PUSH_FORCE_S = 1.0  # ... for this long
BEFORE_PUSH_S = 0.5  # s: the forward speed before a push is averaged over this long
DISTURBANCE_OBSERVE_S = 4.0  # s watched after each disturbance ends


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
    settle = settle_at_zero(rollout, settle_s)
    sim = rollout.sim
    ramp, accelerate, window = (rollout.steps_for(s) for s in (COMMAND_RAMP_S, accelerate_s, window_s))
    force_steps, observe = rollout.steps_for(force_s) if is_force.any() else 0, rollout.steps_for(observe_s)
    begin = draw_steps(draws, accelerate, window, n)  # each robot's disturbance step (after the command's start)
    force_world = np.zeros((n, 3))
    for k in range(accelerate + window + force_steps + observe):
        if k <= ramp:
            rollout.set_command(ramped_commands(target_vx, k, ramp))
        due = begin == k
        if due.any():
            angle = sim.trunk_yaw() + heading
            unit = np.stack([np.cos(angle), np.sin(angle), np.zeros(n)], axis=1)
            if (push := due & is_push).any():
                add_trunk_velocity(sim, magnitude[push, None] * unit[push, :2], push)  # the env's push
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
    max_tilt = masked_max(trace.tilt_deg, trace.alive & (index >= start))
    survived = trace.survived
    before = rollout.steps_for(BEFORE_PUSH_S)
    forward_before = aligned_windows(trace.lin_vel[..., 0], start - before, before).mean(axis=0)
    forward_before = np.where(aligned_windows(trace.alive, start - 1, 1)[0], forward_before, np.nan)
    pushed = aligned_windows(trace.lin_vel[..., :2], start, 1)[0] - aligned_windows(trace.lin_vel[..., :2], start - 1, 1)[0]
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
                cells[:, gi, mi, d] = wilson_share(survived[cell])
                tests[gi, mi, d] = cell.sum()
    by_size = np.array([[wilson_share(survived[is_push & (gait == g) & (magnitude == v)]) for v in push_speeds]
                        for g in gaits]).reshape(len(gaits), len(push_speeds), 3).transpose(2, 0, 1)  # (3, gaits, sizes)
    by_direction = np.array([[wilson_share(survived[upto & (gait == g) & (direction == d)]) for d in range(directions)]
                             for g in gaits]).reshape(len(gaits), directions, 3).transpose(2, 0, 1)  # (3, gaits, dirs)

    def push_row(v: float) -> dict:
        size = is_push & (magnitude == v)
        here = size & standing
        row = {"case": f"push {v:g} m/s"}
        row.update(zip(("survived", "survived_low", "survived_high"), wilson_share(survived[here])))
        row.update({"recovered": fraction_true(np.isfinite(recovery_s[here])), "recovery_time_s": finite_median(recovery_s[here]),
                    "max_tilt_deg": finite_median(max_tilt[here])})
        for g in ("trot", "run"):
            row.update(zip((f"{g}_survived", f"{g}_low", f"{g}_high"), wilson_share(survived[size & (gait == g)])))
            row[f"{g}_passed"] = fraction_true(passed[size & (gait == g)])
        row["left_survived"] = fraction_true(survived[size & left])
        row["right_survived"] = fraction_true(survived[size & right])
        per_direction = [fraction_true(survived[size & (direction == d)]) for d in range(directions)]
        if np.isfinite(per_direction).any():
            weakest = int(np.nanargmin(per_direction))
            row.update(weakest_direction=PUSH_DIRECTIONS[weakest], weakest_direction_survived=per_direction[weakest])
        return row

    force_label = f"force {force_n:g} N for {force_s:g} s"
    groups = [push_row(v) for v in push_speeds]
    if is_force.any():
        row = {"case": force_label}
        row.update(zip(("survived", "survived_low", "survived_high"), wilson_share(survived[is_force])))
        row.update({"recovered": fraction_true(np.isfinite(recovery_s[is_force])),
                    "recovery_time_s": finite_median(recovery_s[is_force]), "max_tilt_deg": finite_median(max_tilt[is_force]),
                    "left_survived": fraction_true(survived[is_force & left]),
                    "right_survived": fraction_true(survived[is_force & right])})
        groups.append(row)

    trot_upto = upto & (gait == "trot")
    trot_by_direction = [fraction_true(survived[trot_upto & (direction == d)]) for d in range(directions)]
    summary = {
        "push_survival": fraction_true(survived[upto & standing]),
        "push_survival_low": wilson_share(survived[upto & standing])[1],
        "push_recovery_time_median_s": finite_median(recovery_s[upto & standing]),
        "force_survival": fraction_true(survived[is_force]),
        **wilson_share_keys("trot_push_survival_upto_2mps", survived[trot_upto]),
        **wilson_share_keys("trot_push_passed_upto_2mps", passed[trot_upto]),
        "trot_push_weakest_direction_survival": float(np.nanmin(trot_by_direction)) if trot_upto.any() else math.nan,
        **wilson_share_keys("run_push_survival_upto_2mps", survived[upto & (gait == "run")]),
        **wilson_share_keys("run_push_passed_upto_2mps", passed[upto & (gait == "run")]),
        "trotting_before_push": fraction_true(at_gait(forward_before, target_vx)[is_push & (gait == "trot")]),
        "trotting_after_push": fraction_true(resumed(trace, target_vx)[is_push & (gait == "trot")]),
        **wilson_share_keys("push_survival_left", survived[upto & left]),
        **wilson_share_keys("push_survival_right", survived[upto & right]),
        "push_survival_above_2mps": fraction_true(survived[is_push & ~upto]),
        "trot_speed_before_push_mps": finite_median(forward_before[is_push & (gait == "trot")]),
        "run_speed_before_push_mps": finite_median(forward_before[is_push & (gait == "run")]),
        **wilson_share_keys("roll_impulse_survival", survived[is_roll]),
        **{f"roll_impulse_survival_{g}": fraction_true(survived[is_roll & (gait == g)]) for g in gaits},
        "roll_impulse_max_tilt_median_deg": finite_median(max_tilt[is_roll]),
    }

    # the plot's series: standing robots' tilt and speed from just before their disturbance
    cases = [(f"push {v:g} m/s", is_push & standing & (magnitude == v)) for v in push_speeds]
    cases += [(force_label, is_force)] if is_force.any() else []
    cases += [("roll impulse, standing", is_roll & standing)] if (is_roll & standing).any() else []
    length = observe + 1
    tilt = aligned_windows(trace.tilt_deg, start - 1, length)
    speed = aligned_windows(np.linalg.norm(trace.velocity[..., :2], axis=-1), start - 1, length)
    alive = aligned_windows(trace.alive, start - 1, length)

    def median_of(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return nanmedian_rows(np.where(alive[:, mask], values[:, mask], np.nan))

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
                     f"trot_push_passed_upto_2mps >= {TROT_PUSH_TARGET.low:g} (trotting_before_push / trotting_after_push: "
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
                "roll_survived": np.array([wilson_share(survived[is_roll & (gait == g)]) for g in gaits]).reshape(-1, 3),
                "recovery_s": recovery_s, "survived": survived, "kind": kind, "gait": gait, "magnitude": magnitude,
                "direction": direction, "disturbance_time_s": begin * dt,  # per robot; time after the command's start
                "velocity_change_body_mps": pushed},  # body-frame (forward, left) velocity over the disturbance's step
        episodes=logged,
    )


def plot_disturbance(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b, c, e) = new_figure(4)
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
        ax.axhline(TROT_PUSH_TARGET.low, color="k", lw=0.8, ls="--")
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
    return save_figure(fig, out_dir, r.name)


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
    run=anti_disturbance, plot=plot_disturbance, targets=(PUSH_SURVIVAL_TARGET, TROT_PUSH_TARGET),
)

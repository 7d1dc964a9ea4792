"""Movie S4, Fig. 4A: the recovery from 45-50 degrees of roll on one foot.

Random numbers: path 3 of the "disturbance_directions" sub-stream (`env.seeding`) draws the
starting rolls and the moments.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.core import yaw_of
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.env.state_edits import forward_speed, gravity_body, ground_contacts, set_attitude
from agile_cli.control.batched import Controller
from agile_cli.evaluation.experiments.protocol import (
    SETTLE_S, aligned_windows, draw_steps, ramped_commands, settle_at_zero,
)
from agile_cli.evaluation.experiments.recovery import (
    ACCELERATE_S, COMMAND_RAMP_S, DISTURBANCE_WINDOW_S, GAIT_SPEEDS, GAIT_TOLERANCE, RECOVERY_HOLD_S, RECOVERY_SPEED,
    RECOVERY_TILT_DEG, RESUME_S, resumed, wilson_share, wilson_share_keys,
)
from agile_cli.evaluation.experiments.result import (
    Target,
    Experiment, ExperimentResult, finite_median, fraction_true, nanmedian_rows,
)
from agile_cli.evaluation.plots import new_figure, save_figure
from agile_cli.evaluation.rollout import Rollout
from agile_cli.evaluation.signals import first_sustained, tilt_deg

ROLL_START_DEG = (45.0, 50.0)  # roll at the start, uniform in this range, half of the robots to each side ...
ROLL_PITCH_DEG = 10.0  # ... pitched this much toward one low-side foot, so that it alone touches the ground
ROLL_TOUCH_DEPTH = 0.001  # m: that foot starts this deep in the ground (a MuJoCo contact from the first step)
ROLL_GAITS = ("stand", "trot")  # set from standing at zero command (the paper's case) and mid-trot
ROLL_RECOVERED_DEG = RECOVERY_TILT_DEG  # recovered: tilt below this for RECOVERY_HOLD_S, from a moment ...
ROLL_WITHIN_S = 1.5  # ... within this long of the start; no fall while watched; and `resumed` at the end
ROLL_OBSERVE_S = 3.0  # s watched after the start
ROLL_RECOVERY_TARGET = Target("roll_recovery", "roll_recovery", low=0.9, set="skills")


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
    settle = settle_at_zero(rollout, settle_s)
    sim = rollout.sim
    ramp, accelerate, window = (rollout.steps_for(s) for s in (COMMAND_RAMP_S, accelerate_s, window_s))
    observe = rollout.steps_for(observe_s)
    begin = draw_steps(draws, accelerate, window, n)
    start_qpos = np.zeros((n, sim.qpos.shape[1]))
    gap = np.zeros(n)
    speed_before = np.zeros(n)
    for k in range(accelerate + window + observe):
        if k <= ramp:
            rollout.set_command(ramped_commands(target_vx, k, ramp))
        if (due := begin == k).any():
            idx = np.flatnonzero(due)
            speed_before[idx] = forward_speed(sim.qpos[idx], sim.qvel[idx])
            start_qpos[idx], gap[idx] = tilt_onto_one_foot(sim.model, sim.qpos[idx], roll[idx], pitch_deg)
            sim.qpos[idx] = start_qpos[idx]
            sim.qvel[idx, 2:6] = 0.0  # horizontal trunk velocity and joint motion kept; no vertical or angular
            sim.refresh_observation()
        rollout.step()
    trace = rollout.trace()
    rollout.close()

    feet_down, others = ground_contacts(sim.model, start_qpos)
    one_foot = (feet_down.sum(axis=1) == 1) & (others == 0)
    start_tilt = tilt_deg(gravity_body(start_qpos))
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
    tilt = aligned_windows(trace.tilt_deg, start - 1, length)
    alive = aligned_windows(trace.alive, start - 1, length)
    labels = {"stand": "standing, zero command", "trot": f"trotting {GAIT_SPEEDS['trot']:g} m/s",
              "run": f"running {GAIT_SPEEDS['run']:g} m/s"}
    groups = []
    for g in gaits:
        m = gait == g
        row = {"case": labels[g], "one_foot_down_at_start": fraction_true(one_foot[m]),
               "start_roll_deg": finite_median(np.degrees(np.abs(roll[m]))), "start_tilt_deg": finite_median(start_tilt[m]),
               "second_foot_height_min_m": float(gap[m].min()), "forward_speed_before_mps": finite_median(speed_before[m])}
        row.update(zip(("recovered", "recovered_low", "recovered_high"), wilson_share(recovered[m])))
        row.update({"recovery_time_s": finite_median(recovery_s[m]), "survived": fraction_true(trace.survived[m]),
                    "upright_in_time": fraction_true(upright_in_time[m]), "resumed": fraction_true(resumed(trace, target_vx)[m])})
        groups.append(row)
    summary = {**wilson_share_keys("roll_recovery", recovered),
               **{k: v for g in gaits for k, v in wilson_share_keys(f"roll_recovery_{g}", recovered[gait == g]).items()},
               "roll_recovery_time_median_s": finite_median(recovery_s), "roll_survival": fraction_true(trace.survived),
               "one_foot_down_at_start": fraction_true(one_foot), "start_tilt_median_deg": finite_median(start_tilt)}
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
                     f"(low, high); target roll_recovery >= {ROLL_RECOVERY_TARGET.low:g}. Second foot height: how far the "
                     "second lowest foot is above the touching one at the start (smallest over the robots)."),
        summary=summary,
        groups=groups,
        series={"time_s": np.arange(length) * dt, "case_labels": np.array([labels[g] for g in gaits]),
                "tilt_deg": np.where(alive, tilt, np.nan), "case_of": np.repeat(np.arange(len(gaits)), envs_per_case),
                "tilt_median_deg": np.stack([nanmedian_rows(np.where(alive[:, gait == g], tilt[:, gait == g], np.nan))
                                             for g in gaits], 1),
                "recovered": np.array([wilson_share(recovered[gait == g]) for g in gaits]).reshape(-1, 3),
                "within_s": np.array(within_s)},
        episodes=[trace.episode(int(np.flatnonzero(gait == g)[0]), f"roll_recovery/{g}") for g in gaits],
    )


def plot_roll_recovery(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b) = new_figure(2)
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
    b.axhline(ROLL_RECOVERY_TARGET.low, color="k", lw=0.8, ls="--", label="target")
    b.set_xticks(x, [str(c) for c in s["case_labels"]], fontsize=7)
    b.set(ylim=(-0.05, 1.05), ylabel="recovered (95% Wilson interval)", title="recovered within the window")
    b.legend(fontsize=7)
    return save_figure(fig, out_dir, r.name)


ROLL_RECOVERY = Experiment(
    name="roll_recovery", title="Movie S4, Fig. 4A: recovery from 45-50 deg of roll on one foot",
    paper=("Fig. 4A / Movie S4: at zero command, after an instantaneous impact, \"even if the roll angle is tilted more "
           "than 45 degrees and the three feet are in the air, the robot is still able to quickly adjust its posture "
           "and maintain its balance\"; Movie S1 adds that while running it regains its balance when close to falling."),
    easier=("The paper's robot reaches that state from a kick, still rolling outward; here the state is set directly "
            "with no roll rate, on the nominal model and flat ground (easier), but also mid-trot (beyond the paper), "
            "and a recovery must be upright within 1.5 s."),
    run=roll_recovery, plot=plot_roll_recovery, targets=(ROLL_RECOVERY_TARGET,),
)

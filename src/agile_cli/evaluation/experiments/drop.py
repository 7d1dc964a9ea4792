"""Movie S4's drop: a walking robot lifted, held in the air, released, and watched walking on.

Random numbers: path 4 of the "disturbance_directions" sub-stream (`env.seeding`) draws the
release tilts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.env.state_edits import hold_trunk, set_attitude
from agile_cli.control.batched import Controller
from agile_cli.evaluation.experiments.protocol import SETTLE_S, forward_commands, settle_at_zero
from agile_cli.evaluation.experiments.recovery import (
    RECOVERY_HOLD_S, RECOVERY_MIN_CONTACTS, RECOVERY_SPEED, RECOVERY_TILT_DEG, wilson_share, wilson_share_keys,
)
from agile_cli.evaluation.experiments.result import (
    Experiment, ExperimentResult, finite_mean, finite_median, fraction_true, group_slices, nanmedian_rows,
)
from agile_cli.evaluation.plots import new_figure, save_figure
from agile_cli.evaluation.rollout import Rollout
from agile_cli.evaluation.signals import first_sustained
from agile_cli.robot import a1

LIFT_HEIGHT = 0.7  # m, trunk height while held (paper: falls from 70 cm)
LIFT_S = 1.0  # s held in the air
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
    settle = settle_at_zero(rollout, settle_s)
    sim = rollout.sim
    rollout.set_command(forward_commands(command_vx, n))
    walk, held = rollout.steps_for(walk_s), rollout.steps_for(lift_s)
    for _ in range(walk):
        rollout.step()
    everyone = np.ones(n, dtype=bool)
    lift_xy, lift_yaw = sim.qpos[:, :2].copy(), sim.trunk_yaw()
    for _ in range(held):
        hold_trunk(sim, everyone, lift_xy, height, lift_yaw)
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
    groups_idx = group_slices(len(cases), envs_per_case)
    groups = [{"case": cases[c].label, "walking_before_lift": fraction_true(alive_at_lift[g]),
               "survived": fraction_true(trace.survived[g]), "recovered": fraction_true(recovered[g]),
               "recovery_time_s": finite_median(recovery_s[g]), "forward_speed_after_landing_mps": finite_mean(forward[g]),
               "walks_on": fraction_true(walks_on[g]) if cases[c].command_mps > 0 else math.nan,
               "feet_touching_ground_while_held": fraction_true(held_contacts[g]),
               "survived_low": wilson_share(trace.survived[g])[1], "release_tilt_deg_max": float(release_tilt[g].max())}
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
            "drop_survival": fraction_true(trace.survived[paper_case]),
            "drop_survival_low": wilson_share(trace.survived[paper_case])[1],
            "drop_recovery_time_median_s": finite_median(recovery_s[paper_case]),
            "drop_forward_speed_after_landing_mps": finite_mean(forward[paper_case]),
            "drop_walks_on": fraction_true(walks_on[paper_case]),
            "drop_walks_on_low": wilson_share(walks_on[paper_case])[1],
            "drop_feet_height_survival": fraction_true(trace.survived[feet_case]),
            **wilson_share_keys(f"{feet}_survival", trace.survived[feet_case]),
            **wilson_share_keys(f"{feet}_walks_on", walks_on[feet_case]),
            f"{feet}_recovery_time_median_s": finite_median(recovery_s[feet_case]),
            f"{feet}_forward_speed_after_landing_mps": finite_mean(forward[feet_case]),
            "drop_zero_command_survival": fraction_true(trace.survived[zero_case]),
            "drop_zero_command_recovery_time_median_s": finite_median(recovery_s[zero_case]),
            "feet_touching_ground_while_held": fraction_true(held_contacts),
        },
        groups=groups,
        series={"time_s": time, "case_labels": np.array([c.label for c in cases]),
                "height_m": trace.position[settle - 1:, :, 2], "release_s": np.array((walk + held) * trace.dt),
                "forward_median_mps": np.stack([nanmedian_rows(np.where(trace.alive[settle - 1:, g], trace.lin_vel[settle - 1:, g, 0], np.nan))
                                                for g in groups_idx], 1)},
        episodes=[trace.episode(g.start, f"drop/case{c}") for c, g in enumerate(groups_idx)],
    )


def plot_drop(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b) = new_figure(2)
    per_case = s["height_m"].shape[1] // max(len(s["case_labels"]), 1)
    for k, label in enumerate(s["case_labels"]):
        a.plot(s["time_s"], s["height_m"][:, k * per_case], color=f"C{k}", lw=1, label=str(label))
        b.plot(s["time_s"], s["forward_median_mps"][:, k], color=f"C{k}", lw=1, label=str(label))
    for ax in (a, b):
        ax.axvline(float(s["release_s"]), color="k", lw=1, ls="--")
    a.set(xlabel="time since the walk began (s)", ylabel="trunk height (m), first robot", title="lift, hold, drop")
    b.set(xlabel="time since the walk began (s)", ylabel="forward speed (m/s), median", title="walking on after landing")
    a.legend(fontsize=7)
    return save_figure(fig, out_dir, r.name)


DROP = Experiment(
    name="drop", title="Movie S4: lifted while walking, dropped from 70 cm",
    paper=("A robot walking forward is lifted, held in the air with its legs under control, and dropped from 70 cm; "
           "it lands and continues to move forward stably."),
    easier=("The paper's robot is lifted by hand and may swing; here it is held perfectly still and upright (the "
            "feet-height case is tilted by up to 10 deg per axis only at the release), on the nominal model. The paper "
            "does not say what is 70 cm up: the trunk (the paper case, the feet fall ~0.43 m) or the feet (harder)."),
    run=drop_test, plot=plot_drop,
)

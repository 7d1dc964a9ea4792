"""Terrains: Movie S5 (slippery floor, outdoor ground) and terrains never seen in training (the
breaking points of the training terrains' features are ladders.py's; how a batch
walks a terrain's maps is traversal.py's).

Out of sample: every map is built from the evaluation seeds `EVALUATION_TERRAIN_SEEDS`
(env/terrain.py), disjoint from the training seed (`EnvConfig.terrain_seed`, 0 by default);
the robots of a terrain are spread over its maps (a plane ground has no map: one batch).
Robots on ramps and steps head across the features: ramps vary along x, so half the robots
head +x and half -x, each moved from its random spawn point to the nearest level spot (the
most level 5% of the ground under the footprint) and spawned the env's clearance above the
highest ground under its feet; robots on the other terrains keep the env's random spawn and
heading. Every robot's count of ramp joints or step edges crossed comes from its trajectory
and the ground's surface samples (`features_crossed`).

Skill targets per terrain (`TRAINING_SKILL`, `UNSEEN_SKILL`) are decided by the Wilson 95%
lower bound of the shares, so a lucky draw of robots or maps cannot pass them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agile_cli.choices import EVALUATION_TERRAINS, TRAINING_TERRAINS
from agile_cli.env.config import EnvConfig
from agile_cli.env.terrain import EVALUATION_TERRAIN_SEEDS, parse_terrain
from agile_cli.control.batched import Controller
from agile_cli.evaluation.experiments.protocol import SETTLE_S, forward_commands
from agile_cli.evaluation.experiments.result import (
    Target,
    Experiment, ExperimentResult, finite_mean, finite_median, fraction_true, masked_mean,
)
from agile_cli.evaluation.experiments.traversal import (
    PROGRESS_SHARE, STEP_EDGE_RISE, alternating_headings, features_of, is_plane, maps_for, maps_text, per_robot, pooled,
    share_with_interval, traverse,
)
from agile_cli.evaluation.plots import new_figure, save_figure


TERRAIN_SET: tuple[str, ...] = TRAINING_TERRAINS + EVALUATION_TERRAINS  # the training terrains as the reference
TERRAIN_SPEED = 1.0  # m/s forward command
TERRAIN_DURATION_S = 8.0
TERRAIN_ACCELERATE_S = 1.0  # excluded from the tracking error: the robot is still speeding up
# Robots per terrain, spread over its maps. The targets are decided by the Wilson 95% lower
# bound, which n robots without a single fall put at n / (n + 3.84): 0.943 at 64, so a
# survival target of 0.95 needs at least 73 robots even for a perfect record. Training
# terrains: 128 robots (no fall 0.971, one 0.957, two 0.945: at most one fall passes 0.95).
# Unseen terrains: 64 robots (the 0.8 targets pass with up to 6 falls: 58 of 64 gives 0.80).
TERRAIN_ROBOTS = 64
TRAINING_TERRAIN_ROBOTS = 128
ACROSS_FEATURES: tuple[str, ...] = ("slopes", "slopes20", "steps")  # robots head +-x, across the features


@dataclass(frozen=True)
class SkillTarget:
    """A terrain's skill target: met when survival_low >= survival, progress_low >= progress
    and tracking_error_mps <= tracking_error_mps."""

    survival: float  # Wilson 95% lower bound of the share of robots that never fell
    progress: float  # Wilson 95% lower bound of the share that covered PROGRESS_SHARE of the distance
    tracking_error_mps: float  # mean |v_xy - c_xy| (the point estimate)


# Decided by the lower bound of the Wilson 95% interval, not by the share itself: with the
# default robot counts a share that only a lucky draw of robots or maps reaches does not pass.
TRAINING_SKILL = SkillTarget(survival=0.95, progress=0.9, tracking_error_mps=0.25)
UNSEEN_SKILL = SkillTarget(survival=0.8, progress=0.8, tracking_error_mps=0.35)


def skill_met(target: SkillTarget, survival_low: float, progress_low: float, tracking_error_mps: float) -> bool:
    """Whether a terrain's numbers meet its target (a missing tracking error does not)."""
    return bool(survival_low >= target.survival and progress_low >= target.progress
                and np.isfinite(tracking_error_mps) and tracking_error_mps <= target.tracking_error_mps)


def seen_in_training(terrain: str, trained_on: Sequence[str]) -> bool:
    """Whether the run trained on this terrain's kind (`trained_on`: the run's training
    terrains, e.g. "steps:0.03" counts for "steps")."""
    return parse_terrain(terrain)[0] in {parse_terrain(t)[0] for t in trained_on}


def skill_target(terrain: str, trained_on: Sequence[str]) -> SkillTarget:
    """The training bar on a terrain the run trained on, the unseen bar elsewhere."""
    return TRAINING_SKILL if seen_in_training(terrain, trained_on) else UNSEEN_SKILL


def _default_robots(terrain: str, trained_on: Sequence[str]) -> int:
    return TRAINING_TERRAIN_ROBOTS if seen_in_training(terrain, trained_on) else TERRAIN_ROBOTS


def terrain_traversal(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs_per_terrain: int | None = None,
                      terrains: Sequence[str] = TERRAIN_SET, speed: float = TERRAIN_SPEED,
                      duration_s: float = TERRAIN_DURATION_S, accelerate_s: float = TERRAIN_ACCELERATE_S,
                      settle_s: float = SETTLE_S,
                      terrain_seeds: Sequence[int] = EVALUATION_TERRAIN_SEEDS,
                      trained_on: Sequence[str] = TRAINING_TERRAINS) -> ExperimentResult:
    """Movie S5 and unseen terrains: survival, progress and tracking at a fixed forward
    command, per terrain, on the evaluation maps. `trained_on`: the run's training terrains
    (the suite passes the run's own; the default pipeline's by default): those get the
    training bar and TRAINING_TERRAIN_ROBOTS, the others the unseen bar and TERRAIN_ROBOTS
    (envs_per_terrain, if given: that many on every terrain)."""
    trained_on = tuple(trained_on)
    groups, episodes, series = [], [], {}
    mean_vx, time = [], None
    for terrain in terrains:  # one batch per terrain and map: the ground is part of the model
        robots = _default_robots(terrain, trained_on) if envs_per_terrain is None else envs_per_terrain
        features = features_of(terrain)
        batches = []
        for terrain_seed, n in maps_for(terrain, robots, terrain_seeds):
            trace, settle, ground = traverse(controller, env_cfg, seed, terrain, terrain_seed, forward_commands(speed, n),
                                              alternating_headings(n) if features else None,
                                              duration_s=duration_s, settle_s=settle_s)
            batches.append(per_robot(trace, settle, accelerate_s, ground, features))
            if not episodes or episodes[-1].label != f"terrains/{terrain}":
                episodes.append(trace.episode(0, f"terrains/{terrain}"))
            time = trace.time[settle - 1:] - trace.time[settle - 1]
        r = pooled(batches)
        seen = seen_in_training(terrain, trained_on)
        target = skill_target(terrain, trained_on)
        survival, survival_low, survival_high = share_with_interval(r["survived"])
        progress, progress_low, progress_high = share_with_interval(r["progressed"])
        error = finite_mean(r["error_xy"])
        met = skill_met(target, survival_low, progress_low, error)
        seeds = sorted(set(int(v) for v in r["terrain_seed"]))
        per_map = ", ".join(f"{s}: {fraction_true(r['survived'][r['terrain_seed'] == s]):.3g}" for s in seeds)
        plane = is_plane(terrain)
        groups.append({
            "terrain": terrain, "seen_in_training": seen, "maps": "plane" if plane else ", ".join(map(str, seeds)),
            # provenance: the maps evaluated, and those the run also trained on (in sample)
            "map_seeds": [] if plane else seeds,
            "in_sample_maps": [s for s in seeds if seen and not plane and s == env_cfg.terrain_seed],
            "robots": robots, "headings": "+x / -x" if features else "random",
            "survived": survival, "survival_low": survival_low, "survival_high": survival_high,
            "progress": progress, "progress_low": progress_low, "progress_high": progress_high,
            "tracking_error_mps": error, "vx_error_mps": finite_mean(r["error_vx"]),
            "abs_yaw_rate_radps": finite_mean(r["yaw_rate"]),
            "distance_m": finite_median(np.where(r["survived"], r["distance_m"], np.nan)),
            "features_crossed": finite_median(r["features_crossed"]),
            "stepping_frequency_hz": finite_median(r["frequency"]), "foot_slip_mps": finite_median(r["slip"]),
            "survival_per_map": per_map if len(seeds) > 1 else "", "skill_met": met,
        })
        mean_vx.append(masked_mean(r["vx_series"], r["alive_series"], axis=1))
        for key in ("features_crossed", "terrain_seed", "heading_rad", "distance_m", "survived", "progressed"):
            series[f"{terrain}/{key}"] = r[key]  # per robot
    by_name = {row["terrain"]: row for row in groups}
    unseen = [row for row in groups if not row["seen_in_training"]]
    summary = {  # the paper set's keys (TERRAIN_TARGETS)
        "survival_unseen_terrains": finite_mean([row["survived"] for row in unseen]),
        "tracking_error_unseen_mps": finite_mean([row["tracking_error_mps"] for row in unseen]),
        # provenance: what the run trained on, on which map, and which maps were evaluated
        "trained_on": list(trained_on), "training_terrain_seed": env_cfg.terrain_seed,
        "evaluation_terrain_seeds": [int(v) for v in terrain_seeds],
        "unseen_terrains": [row["terrain"] for row in unseen],
    }
    for name in ("flat", "slopes", "steps", "slippery"):
        if name in by_name:
            summary[f"{name}_survived"] = by_name[name]["survived"]
            summary[f"{name}_tracking_error_mps"] = by_name[name]["tracking_error_mps"]
            summary[f"{name}_foot_slip_mps"] = by_name[name]["foot_slip_mps"]
    for row in groups:  # the skill targets, per terrain
        name = row["terrain"]
        for key in ("survival", "survival_low", "progress", "progress_low", "tracking_error_mps", "skill_met"):
            summary[f"{name}_{key}"] = row["survived" if key == "survival" else key]
    summary["terrain_skills_met"] = sum(row["skill_met"] for row in groups)
    summary["terrain_skills_tested"] = len(groups)
    return TERRAINS.result(
        definitions=_terrain_definitions(env_cfg, envs_per_terrain, terrain_seeds, speed, duration_s, accelerate_s,
                                         trained_on, [row["terrain"] for row in unseen]),
        summary=summary, groups=groups,
        series={"time_s": time if time is not None else np.zeros(0), "terrains": np.array(list(terrains)),
                "mean_vx_mps": np.stack(mean_vx, axis=1) if mean_vx else np.zeros((0, 0)), "command_mps": np.array(speed),
                **series},
        episodes=episodes,
    )


def _robots_text(envs_per_terrain: int | None) -> str:
    if envs_per_terrain is not None:
        return f"{envs_per_terrain} robots per terrain"
    return (f"{TRAINING_TERRAIN_ROBOTS} robots per training terrain and {TERRAIN_ROBOTS} per unseen terrain "
            "(so that a survival target of 0.95 can pass by its lower bound)")


def _terrain_definitions(env_cfg: EnvConfig, envs_per_terrain: int | None, terrain_seeds: Sequence[int], speed: float,
                         duration_s: float, accelerate_s: float, trained_on: Sequence[str], unseen: Sequence[str]) -> str:
    targets = "; ".join(f"{label}: survival_low >= {t.survival:g}, progress_low >= {t.progress:g}, tracking error "
                        f"<= {t.tracking_error_mps:g} m/s" for label, t in (("training terrains", TRAINING_SKILL),
                                                                            ("unseen terrains", UNSEEN_SKILL)))
    return (f"{_robots_text(envs_per_terrain)}, forward command {speed:g} m/s for {duration_s:g} s; the "
            f"first {accelerate_s:g} s after the command are excluded from the errors. "
            f"{maps_text(env_cfg, terrain_seeds)}"
            f"On ramps and steps ({', '.join(ACROSS_FEATURES)}) the robots head across the features, +x or -x (half "
            "each), from the level spot nearest their random spawn point (the most level 5% of the ground under the "
            "footprint), 9 cm above the highest ground under their feet (the env's spawn clearance on box grounds: "
            "4 cm, plus 5); on the other terrains they keep the env's random spawn point and heading, 4 cm above a "
            "plane or the tiles, 9 cm above the stones under the trunk on rough. Survival: no trunk or hip contact "
            f"and no tip-over for the whole rollout. Progress: survived and covered at least {PROGRESS_SHARE:g} of the commanded distance ({speed * duration_s:g} m) along the "
            "starting heading. Shares come with their Wilson 95% interval (low, high). Tracking error: mean "
            "|v_xy - c_xy| of the body-frame velocity over the measured samples, a fallen robot's samples after its "
            "fall counting as standing still (error |c_xy|), so it stays in the mean; vx error: mean |v_x - c_x| "
            "likewise. "
            "Distance: median progress along the starting heading (survivors). Features crossed: median over robots "
            f"of the ramp joints or step edges (up or down, rise >= {STEP_EDGE_RISE * 100:g} cm) the trunk crossed along "
            f"x before any fall (each once, however often the robot went back and forth over it; per robot in the "
            f"series). Skill met ({targets}) is decided by the lower bounds, so a lucky draw cannot pass. Foot slip: "
            f"mean horizontal speed of the feet while in contact. This run trained on {', '.join(trained_on)} (its "
            f"own config: these get the training bar, on other maps); {', '.join(unseen) or 'none'} were never seen "
            "in training (the unseen bar; survival_unseen_terrains averages them). Provenance per terrain: map_seeds "
            "(the maps evaluated) and in_sample_maps (those the run also trained on). paper-set keys (survival_unseen_terrains: the mean survival of the unseen terrains, ..._survived, "
            "..._tracking_error_mps) come from the same rollouts.")


def plot_terrains(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b, c) = new_figure(3)
    names = [row["terrain"] for row in r.groups]
    x = np.arange(len(names))
    for offset, key, label in ((-0.2, "survived", "survival"), (0.2, "progress", "progress")):
        value = np.array([row[key] for row in r.groups], dtype=float)
        low = np.array([row[f"{label}_low"] for row in r.groups], dtype=float)
        high = np.array([row[f"{label}_high"] for row in r.groups], dtype=float)
        a.bar(x + offset, value, width=0.4, label=f"{label} (Wilson 95%)",
              yerr=np.maximum(np.stack([value - low, high - value]), 0.0), capsize=2)
    targets = [TRAINING_SKILL if row["seen_in_training"] else UNSEEN_SKILL for row in r.groups]
    for k, target in enumerate(targets):
        a.plot([k - 0.4, k], [target.survival] * 2, color="k", lw=1)
        a.plot([k, k + 0.4], [target.progress] * 2, color="k", lw=1)
    a.set_xticks(x, names, rotation=30)
    a.set(ylim=(0, 1.05), title=f"forward command {float(s['command_mps']):g} m/s (black: targets)")
    a.legend(fontsize=7)
    error = [np.nan if row["tracking_error_mps"] is None else row["tracking_error_mps"] for row in r.groups]
    b.bar(x, error, width=0.6, color=["tab:green" if row["skill_met"] else "tab:red" for row in r.groups])
    for k, target in enumerate(targets):
        b.plot([k - 0.3, k + 0.3], [target.tracking_error_mps] * 2, color="k", lw=1)
    b.set_xticks(x, names, rotation=30)
    b.set(ylabel="tracking error (m/s)", title="tracking error (green: skill met; black: target)")
    for k, name in enumerate(s["terrains"]):
        c.plot(s["time_s"], s["mean_vx_mps"][:, k], lw=1, label=str(name))
    c.axhline(float(s["command_mps"]), color="k", lw=1, ls="--")
    c.set(xlabel="time since command (s)", ylabel="forward speed (m/s), mean of standing robots", title="speed per terrain")
    c.legend(fontsize=7)
    return save_figure(fig, out_dir, r.name)


# The paper set reads survival and flat tracking; the skills set each terrain's skill flag
# (TRAINING_SKILL or UNSEEN_SKILL by the Wilson lower bounds, decided above).
TERRAIN_TARGETS = (
    Target("terrains", "slopes_survived", low=0.95),
    Target("terrains", "steps_survived", low=0.95),
    Target("terrains", "survival_unseen_terrains", low=0.8),
    Target("terrains", "flat_tracking_error_mps", high=0.1),
    *(Target("terrains", f"{terrain}_skill_met", set="skills") for terrain in TERRAIN_SET),
)


TERRAINS = Experiment(
    name="terrains", title="Movie S5 and unseen terrains: slippery floor, rough, soft, tiles, 20-degree slopes",
    paper=("On a wet, slippery floor the controller adjusts cadence and footfalls when a foot slips and crosses "
           "with stability where an MPC controller falls; outdoors it traverses mud, grass, gravel and slopes "
           "under 20 degrees never seen in training (Movie S5, shown, not counted). Here every terrain, the "
           "training ones included, is tested on maps drawn from evaluation seeds the policy never trained on, "
           "with a skill target per terrain (survival, progress, tracking) decided by the Wilson lower bound."),
    easier=("Mud, grass and gravel are approximated by a soft contact, low-friction tiles and 10 cm stones with "
            "tops within +-2 cm; the paper's outdoor ground was real and varied. Every robot starts from a level "
            "spot or a plane, walks straight ahead at one speed on a nominal model (no pushes, noise or "
            "randomization) and the ramps and steps come from the training generators (other draws, same kinds)."),
    run=terrain_traversal, plot=plot_terrains, targets=TERRAIN_TARGETS,
)

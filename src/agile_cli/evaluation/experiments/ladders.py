"""Fig. 5C asked further: the breaking points of the training terrains' features, on ladders of
steps and slopes raised rung by rung past training, walked as in the terrains experiment
(traversal.py), on the evaluation maps.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.terrain import EVALUATION_TERRAIN_SEEDS
from agile_cli.control.batched import Controller
from agile_cli.evaluation.experiments.protocol import SETTLE_S, forward_commands
from agile_cli.evaluation.experiments.result import Experiment, ExperimentResult, finite_mean, finite_median
from agile_cli.evaluation.experiments.terrain import TERRAIN_ACCELERATE_S
from agile_cli.evaluation.experiments.traversal import (
    PROGRESS_SHARE, alternating_headings, features_of, maps_for, maps_text, per_robot, pooled, share_with_interval,
    traverse,
)
from agile_cli.evaluation.plots import new_figure, save_figure

# Graded ladders beyond training (the training terrains are the first rungs: 5 cm steps,
# slopes up to 15 deg), built with the graded training terrains "steps:<rise>" and
# "slopes:<max angle>" of env/terrain.py on the evaluation maps.
BREAKING_STEP_RISES_M: tuple[float, ...] = (0.05, 0.075, 0.10, 0.125, 0.15, 0.175, 0.20)
BREAKING_SLOPE_ANGLES_DEG: tuple[float, ...] = (15.0, 20.0, 25.0, 30.0, 35.0)
BREAKING_SPEEDS_MPS: tuple[float, ...] = (1.0, 2.0)
# Robots per rung and speed, spread over the maps (8 per map): the survival share of a rung
# reads in steps of 1/24 = 0.04, its Wilson interval at 50% is about +-0.19.
BREAKING_ROBOTS = 24
BREAKING_DURATION_S = 6.0  # 6 m at 1 m/s (3/4 of a map period: 12 of its 16 ramps), 12 m at 2 m/s
BREAKING_SURVIVAL = 0.5  # the breaking point: the lowest rung whose survival falls below this
LADDERS: dict[str, tuple[str, str, float]] = {  # ladder -> (summary unit, table unit, scale to that unit)
    "steps": ("rise_m", "rise (cm)", 100.0), "slopes": ("angle_deg", "steepest ramp (deg)", 1.0),
}


def _speed_tag(speed: float) -> str:
    return f"{speed:g}mps"


def breaking_points(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *,
                    robots_per_speed: int = BREAKING_ROBOTS,
                    step_rises: Sequence[float] = BREAKING_STEP_RISES_M,
                    slope_angles: Sequence[float] = BREAKING_SLOPE_ANGLES_DEG,
                    speeds: Sequence[float] = BREAKING_SPEEDS_MPS, duration_s: float = BREAKING_DURATION_S,
                    accelerate_s: float = TERRAIN_ACCELERATE_S, settle_s: float = SETTLE_S,
                    terrain_seeds: Sequence[int] = EVALUATION_TERRAIN_SEEDS) -> ExperimentResult:
    """Fig. 5C asked further: survival on steps and slopes steeper than in training, at each
    speed, and the breaking point of each ladder (the lowest rung below BREAKING_SURVIVAL)."""
    ladders = {"steps": [(float(v), f"steps:{v:g}") for v in step_rises],
               "slopes": [(float(v), f"slopes:{v:g}") for v in slope_angles]}
    groups, summary, series, episodes = [], {}, {"speeds_mps": np.array(speeds, dtype=float)}, []
    for ladder, rungs in ladders.items():
        if not rungs:
            continue
        unit, _, scale = LADDERS[ladder]
        survival = np.full((len(rungs), len(speeds)), np.nan)
        low, high, progressed = survival.copy(), survival.copy(), survival.copy()
        rows, rung_episodes = [], []
        for i, (level, terrain) in enumerate(rungs):
            batches = []
            for terrain_seed, n in maps_for(terrain, robots_per_speed, terrain_seeds):
                vx = np.repeat(np.asarray(speeds, dtype=float), n)  # speed-major: each speed heads +x / -x half each
                yaw = np.tile(alternating_headings(n), len(speeds))
                trace, settle, ground = traverse(controller, env_cfg, seed, terrain, terrain_seed,
                                                  forward_commands(vx, len(vx)), yaw, duration_s=duration_s, settle_s=settle_s)
                batches.append(per_robot(trace, settle, accelerate_s, ground, features_of(terrain)))
                if len(batches) == 1:
                    rung_episodes.append(trace.episode(0, f"breaking_points/{ladder}"))
            r = pooled(batches)
            for j, speed in enumerate(speeds):
                sel = np.isclose(r["speed_mps"], speed)
                survival[i, j], low[i, j], high[i, j] = share_with_interval(r["survived"][sel])
                progress, progress_low, progress_high = share_with_interval(r["progressed"][sel])
                progressed[i, j] = progress
                rows.append({
                    "ladder": ladder, "level": level * scale, "unit": LADDERS[ladder][1], "speed_mps": speed,
                    "robots": int(sel.sum()), "maps": ", ".join(map(str, sorted(set(r["terrain_seed"][sel].tolist())))),
                    "survived": survival[i, j], "survival_low": low[i, j], "survival_high": high[i, j],
                    "progress": progress, "progress_low": progress_low, "progress_high": progress_high,
                    "tracking_error_mps": finite_mean(r["error_xy"][sel]),
                    "features_crossed": finite_median(r["features_crossed"][sel]),
                    "broken": bool(survival[i, j] < BREAKING_SURVIVAL), "breaking_point": False,
                    "progress_broken": bool(progress < BREAKING_SURVIVAL),
                })
        levels = np.array([level for level, _ in rungs])
        breaking = np.full(len(speeds), np.nan)
        for j, speed in enumerate(speeds):
            below = np.flatnonzero(survival[:, j] < BREAKING_SURVIVAL)
            k = int(below[0]) if below.size else None
            held = levels[k - 1] if k not in (None, 0) else (levels[-1] if k is None else np.nan)
            if k is not None:
                breaking[j] = levels[k]
                rows[k * len(speeds) + j]["breaking_point"] = True
            summary[f"{ladder}_breaking_{unit}_{_speed_tag(speed)}"] = breaking[j]
            summary[f"{ladder}_held_{unit}_{_speed_tag(speed)}"] = float(held)
            short = np.flatnonzero(progressed[:, j] < BREAKING_SURVIVAL)  # standing still breaks at the first rung
            summary[f"{ladder}_progress_breaking_{unit}_{_speed_tag(speed)}"] = levels[short[0]] if short.size else np.nan
        # the representative robot (first map, first speed, heading +x) on the rung where the ladder first
        # broke at any speed (the top rung if it never broke)
        first = np.flatnonzero(np.isfinite(breaking))
        episodes.append(rung_episodes[int(np.flatnonzero(levels == breaking[first[0]])[0]) if first.size else -1])
        groups += rows
        series.update({f"{ladder}_levels": levels * scale, f"{ladder}_survival": survival, f"{ladder}_low": low,
                       f"{ladder}_high": high, f"{ladder}_breaking": breaking * scale})
    return BREAKING_POINTS.result(
        definitions=_breaking_definitions(env_cfg, robots_per_speed, speeds, duration_s, terrain_seeds),
        summary=summary, groups=groups, series=series, episodes=episodes,
    )


def _breaking_definitions(env_cfg: EnvConfig, robots_per_speed: int, speeds: Sequence[float], duration_s: float,
                          terrain_seeds: Sequence[int]) -> str:
    return (f"Ladders: steps whose every edge rises the rung's height (terrain steps:<rise>, blocks 0.4-1 m, each "
            "0 or the rise) and slopes whose ramps (0.5 m long, across x) spread their inclinations evenly over 0 "
            "to the rung's angle (slopes:<angle>: the rung is the steepest ramp; a robot walking one 8 m period "
            f"crosses all 16 ramps). {robots_per_speed} robots per rung and forward command "
            f"({', '.join(f'{v:g}' for v in speeds)} m/s) for {duration_s:g} s, heading +x or -x (half each) across "
            f"the features from the level spot nearest a random spawn point. {maps_text(env_cfg, terrain_seeds)}"
            f"Survival: no trunk or hip contact and no tip-over; the breaking point of a ladder at a speed is the "
            f"lowest rung whose survival falls below {BREAKING_SURVIVAL:g} (summary ..._breaking_..., none: the "
            "ladder held to its top), ..._held_... the rung below it (none: even the first rung broke). Survival "
            "alone does not ask the robot to move (a robot standing still survives most rungs), so "
            f"..._progress_breaking_... is the lowest rung where the share that survived and covered "
            f"{PROGRESS_SHARE:g} of the commanded distance falls below {BREAKING_SURVIVAL:g}. Survival need not fall "
            "monotonically; the table shows every rung with its Wilson 95% interval. Progress and features crossed "
            "as in the terrains experiment.")


def plot_breaking_points(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    ladders = [name for name in LADDERS if f"{name}_levels" in s]
    fig, axes = new_figure(max(1, len(ladders)))
    for ax, ladder in zip(axes, ladders):
        levels = s[f"{ladder}_levels"]
        for j, speed in enumerate(s["speeds_mps"]):
            value, low, high = s[f"{ladder}_survival"][:, j], s[f"{ladder}_low"][:, j], s[f"{ladder}_high"][:, j]
            line = ax.errorbar(levels, value, yerr=np.maximum(np.stack([value - low, high - value]), 0.0), marker="o",
                               lw=1, capsize=2, label=f"{speed:g} m/s")
            if np.isfinite(s[f"{ladder}_breaking"][j]):
                ax.axvline(s[f"{ladder}_breaking"][j], color=line[0].get_color(), lw=1, ls=":")
        ax.axhline(BREAKING_SURVIVAL, color="k", lw=1, ls="--")
        ax.axvline(levels[0], color="grey", lw=4, alpha=0.3, label="training")
        ax.set(xlabel=LADDERS[ladder][1], ylabel="survival (Wilson 95%)", ylim=(-0.02, 1.05),
               title=f"{ladder}: breaking points (dotted) where survival < {BREAKING_SURVIVAL:g}")
        ax.legend(fontsize=7)
    return save_figure(fig, out_dir, r.name)


BREAKING_POINTS = Experiment(
    name="breaking_points", title="Fig. 5C further: where steps and slopes beyond training break the controller",
    paper=("The paper trains on the terrains of Fig. 5C (5 cm steps, slopes up to 15 degrees) and shows the "
           "controller on outdoor slopes under 20 degrees (Movie S5); it does not say where it breaks. Here the "
           "steps and slopes are raised rung by rung past training, at 1 and 2 m/s, on maps of the evaluation "
           "seeds, to find the rise and the angle where survival falls below 50%."),
    easier=("The ladders are the training generators with a larger rise or maximum angle: regular blocks and "
            "0.5 m ramps crossed head-on from a level start, on the nominal model; a slopes rung's angle is its "
            "steepest ramp, the others are gentler, and real stairs or hills are neither."),
    run=breaking_points, plot=plot_breaking_points,
)

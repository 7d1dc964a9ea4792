"""Terrains: Movie S5 (slippery floor, outdoor ground), terrains never seen in training, and
the breaking points of the training terrains' features (Fig. 5C, taken further).

Out of sample: every map is built from the evaluation seeds `EVALUATION_TERRAIN_SEEDS`
(env/terrain.py), disjoint from the training seed (`EnvConfig.terrain_seed`, 0 by default);
the robots of a terrain are spread over its maps (a plane ground has no map: one batch).
Robots on ramps and steps head across the features: ramps vary along x, so half the robots
head +x and half -x, each moved from its random spawn point to the nearest level spot (the
most level 5% of the ground under the footprint) and spawned the env's clearance above the
highest ground under its feet; robots on the other terrains keep the env's random spawn and
heading. Every robot's count of ramp joints or step edges crossed comes from its trajectory
and the ground's surface samples (`_features_crossed`).

Skill targets per terrain (`TRAINING_SKILL`, `UNSEEN_SKILL`) are decided by the Wilson 95%
lower bound of the shares, so a lucky draw of robots or maps cannot pass them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.state_edits import hold_trunk
from agile_cli.env.terrain import (
    EVALUATION_TERRAIN_SEEDS, EVALUATION_TERRAINS, PERIOD, SAMPLE_RESOLUTION, TRAINING_TERRAINS, ground_height,
    make_ground, parse_terrain, wrap_xy,
)
from agile_cli.evaluation.controllers import Controller
from agile_cli.evaluation.experiments.protocol import SETTLE_S, _commands, _in_start_frame, _settle
from agile_cli.evaluation.experiments.result import (
    Experiment, ExperimentResult, _fraction, _masked_mean, _mean, _median, wilson_interval,
)
from agile_cli.evaluation.plots import _figure, _save
from agile_cli.evaluation.rollout import Rollout, Trace
from agile_cli.evaluation.signals import slip_speed, stepping_frequency, tracking_errors
from agile_cli.robot.a1 import Ground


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
PROGRESS_SHARE = 0.8  # a robot progresses when it covers this share of the commanded distance
STEP_EDGE_RISE = 0.05  # m: a step edge counts as crossed from this rise (the training steps' 5 cm)
ACROSS_FEATURES: tuple[str, ...] = ("slopes", "slopes20", "steps")  # robots head +-x, across the features
# The robot's footprint around the trunk centre, for level spawn spots: the feet stand at
# x +-0.18 m, y +-0.13 m (plus their 2 cm radius and a margin).
FOOTPRINT_HALF_M = (0.25, 0.17)
LEVEL_SHARE = 0.05  # spawn spots: the most level 5% of the ground ...
LEVEL_TOLERANCE_M = 0.005  # ... or every spot whose footprint spans at most 5 mm, if more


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


def _features(terrain: str) -> str | None:
    """What a robot crosses on `terrain`: "ramps" (slopes), "edges" (steps), or None."""
    base = parse_terrain(terrain)[0]
    return {"slopes": "ramps", "slopes20": "ramps", "steps": "edges"}.get(base)


# ---------------------------------------------------------------------------- spawn, features
def _level_spots(ground: Ground) -> tuple[np.ndarray, np.ndarray]:
    """Spawn spots over one period (K, 2) and the highest ground under the footprint at each
    (K,): the most level LEVEL_SHARE of the 5 cm grid, or every spot spanning at most
    LEVEL_TOLERANCE_M if that is more."""
    g = np.arange(-PERIOD / 2, PERIOD / 2, SAMPLE_RESOLUTION)
    x, y = (a.ravel() for a in np.meshgrid(g, g))
    # 5 x 3 points over the footprint: closer than the narrowest step block (0.4 m), so none is missed
    fx, fy = (a.ravel() for a in np.meshgrid(np.linspace(-FOOTPRINT_HALF_M[0], FOOTPRINT_HALF_M[0], 5),
                                             np.linspace(-FOOTPRINT_HALF_M[1], FOOTPRINT_HALF_M[1], 3)))
    h = ground_height(ground, x[:, None] + fx, y[:, None] + fy)
    top, spread = h.max(axis=1), h.max(axis=1) - h.min(axis=1)
    level = spread <= max(LEVEL_TOLERANCE_M, float(np.quantile(spread, LEVEL_SHARE)))
    return np.stack([x, y], axis=1)[level], top[level]


def _head_across(rollout: Rollout, yaw: np.ndarray) -> None:
    """Move every robot to the level spot nearest its random spawn point, heading `yaw`, the
    env's spawn clearance above the highest ground under its feet (before settling)."""
    sim = rollout.sim
    xy = sim.qpos[:, :2].copy()
    clearance = sim.qpos[:, 2] - ground_height(sim.ground, xy[:, 0], xy[:, 1])
    spots, top = _level_spots(sim.ground)
    nearest = np.argmin(np.linalg.norm(wrap_xy(spots[None] - xy[:, None]), axis=-1), axis=1)
    hold_trunk(sim, np.ones(len(xy), dtype=bool), spots[nearest], top[nearest] + clearance, np.asarray(yaw, float))


def _feature_boundaries(ground: Ground, kind: str) -> np.ndarray:
    """(rows of ground.heights, B) x positions in [-PERIOD/2, PERIOD/2) of the features along
    x on each row, +inf padded: "ramps" the joints (where the inclination changes, always at
    a surface sample: ramps are 0.5 m long), "edges" the step edges rising at least
    STEP_EDGE_RISE (halfway between the samples either side)."""
    h = np.asarray(ground.heights)
    xs = np.linspace(-ground.half_x, ground.half_x, h.shape[1])
    inside = np.flatnonzero((xs >= -PERIOD / 2 - 1e-9) & (xs < PERIOD / 2 - 1e-9))
    if kind == "ramps":
        at, hit = xs[inside], np.abs(h[:, inside + 1] - 2 * h[:, inside] + h[:, inside - 1]) > 1e-9
    else:
        at, hit = xs[inside] + (xs[1] - xs[0]) / 2, np.abs(h[:, inside + 1] - h[:, inside]) >= STEP_EDGE_RISE - 1e-9
    width = max(1, int(hit.sum(axis=1).max()))
    out = np.full((h.shape[0], width), np.inf)
    for r, row in enumerate(hit):
        out[r, :row.sum()] = at[row]
    return out


def _features_crossed(trace: Trace, start: int, ground: Ground, kind: str) -> np.ndarray:
    """(N,) ramp joints or step edges each robot's trunk crossed along x from sample `start`
    while it stood: the number of distinct boundaries between the farthest points it reached
    either way (walking back and forth over one edge counts it once). Each move between
    samples counts the boundaries of the surface row the trunk was on."""
    bounds = _feature_boundaries(ground, kind)
    per_period = np.isfinite(bounds).sum(axis=1)
    x, y = trace.position[start:, :, 0], trace.position[start:, :, 1]
    nrow = bounds.shape[0]
    rows = np.rint((wrap_xy(y) + ground.half_y) / (2 * ground.half_y) * (nrow - 1)).astype(int)
    rows = np.clip(rows, 0, nrow - 1)[:-1]  # the row of each move's first sample

    def below(xv: np.ndarray) -> np.ndarray:  # boundaries at or below xv on the row, counted from x = -inf
        periods = np.floor((xv + PERIOD / 2) / PERIOD)
        return per_period[rows] * periods + (bounds[rows] <= wrap_xy(xv)[..., None]).sum(-1)

    moved = np.where(trace.alive[start + 1:], below(x[1:]) - below(x[:-1]), 0.0)
    net = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(moved, axis=0)])
    return net.max(axis=0) - net.min(axis=0)


# ---------------------------------------------------------------------------- one batch, per robot
def _traverse(controller: Controller, env_cfg: EnvConfig, seed: int, terrain: str, terrain_seed: int,
              command: np.ndarray, yaw: np.ndarray | None, *, duration_s: float, settle_s: float
              ) -> tuple[Trace, int, Ground]:
    """One batch on map `terrain_seed` of `terrain`: spawn (heading `yaw` from level spots, or
    the env's random spawn for None), settle at zero command, hold `command` (N, 3)."""
    cfg = env_cfg.model_copy(deep=True)
    cfg.terrain_seed = terrain_seed
    rollout = Rollout(controller, cfg, len(command), seed, duration_s=settle_s + duration_s, terrain=terrain)
    if yaw is not None:
        _head_across(rollout, yaw)
    settle = _settle(rollout, settle_s)
    rollout.set_command(command)
    for _ in range(rollout.steps_for(duration_s)):
        rollout.step()
    trace, ground = rollout.trace(), rollout.sim.ground
    rollout.close()
    return trace, settle, ground


def _per_robot(trace: Trace, settle: int, accelerate_s: float, ground: Ground, features: str | None) -> dict[str, np.ndarray]:
    """Every robot's numbers of one batch (arrays over robots last)."""
    measured = slice(settle + int(round(accelerate_s / trace.dt)), trace.steps)
    alive = trace.alive[measured]
    v, c = trace.lin_vel[measured], trace.command[measured]
    error_xy, _ = tracking_errors(v, trace.ang_vel[measured], alive, c)  # a fallen robot: standing still
    window = trace.physics_window(measured.start, trace.steps)
    contact, survived = trace.foot_contact[window], trace.survived
    start = settle - 1  # the state at the command's start
    distance = _in_start_frame(trace.position[-1:], trace.position[start, :, :2], trace.yaw[start])[0, :, 0]
    commanded = trace.command[settle:, :, 0].sum(axis=0) * trace.dt  # m, along the starting heading
    crossed = (_features_crossed(trace, start, ground, features) if features
               else np.full(trace.command.shape[1], np.nan))
    return {
        "speed_mps": trace.command[-1, :, 0], "survived": survived,
        "progressed": survived & (distance >= PROGRESS_SHARE * commanded),
        "distance_m": distance, "features_crossed": crossed,
        "error_xy": error_xy, "error_vx": np.abs(np.where(alive, v[..., 0], 0.0) - c[..., 0]).mean(axis=0),
        "yaw_rate": _masked_mean(np.abs(trace.ang_vel[measured, :, 2]), alive, axis=0),
        "frequency": np.where(survived, stepping_frequency(contact, trace.physics_dt), np.nan),
        "slip": np.where(survived, slip_speed(contact, trace.foot_vel[window][..., :2]), np.nan),
        "terrain_seed": np.full(trace.command.shape[1], trace.terrain_seed), "heading_rad": trace.yaw[start],
        "vx_series": trace.lin_vel[start:, :, 0], "alive_series": trace.alive[start:],  # (T, N)
    }


def _pool(batches: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The per-robot numbers of several batches as one (robots concatenated)."""
    return {key: np.concatenate([b[key] for b in batches], axis=-1) for key in batches[0]}


def _share(mask: np.ndarray) -> tuple[float, float, float]:
    """Share of True, with its Wilson 95% interval."""
    low, high = wilson_interval(int(np.sum(mask)), int(np.size(mask)))
    return _fraction(mask), low, high


def _is_plane(terrain: str) -> bool:
    """A plane ground: the same whatever the seed (flat, slippery, soft)."""
    return make_ground(terrain, 0).kind == "plane"


def _maps(terrain: str, robots: int, terrain_seeds: Sequence[int]) -> list[tuple[int, int]]:
    """(terrain seed, robots) per batch: the robots spread over the maps as evenly as they go;
    a plane ground has no map (one batch)."""
    if _is_plane(terrain):
        return [(terrain_seeds[0], robots)]
    counts = [len(part) for part in np.array_split(np.arange(robots), len(terrain_seeds))]
    return [(s, k) for s, k in zip(terrain_seeds, counts) if k > 0]


def _alternating(n: int) -> np.ndarray:
    """Headings +x, -x, +x, ... (half each)."""
    return np.where(np.arange(n) % 2 == 0, 0.0, np.pi)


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
        features = _features(terrain)
        batches = []
        for terrain_seed, n in _maps(terrain, robots, terrain_seeds):
            trace, settle, ground = _traverse(controller, env_cfg, seed, terrain, terrain_seed, _commands(speed, n),
                                              _alternating(n) if features else None,
                                              duration_s=duration_s, settle_s=settle_s)
            batches.append(_per_robot(trace, settle, accelerate_s, ground, features))
            if not episodes or episodes[-1].label != f"terrains/{terrain}":
                episodes.append(trace.episode(0, f"terrains/{terrain}"))
            time = trace.time[settle - 1:] - trace.time[settle - 1]
        r = _pool(batches)
        seen = seen_in_training(terrain, trained_on)
        target = skill_target(terrain, trained_on)
        survival, survival_low, survival_high = _share(r["survived"])
        progress, progress_low, progress_high = _share(r["progressed"])
        error = _mean(r["error_xy"])
        met = skill_met(target, survival_low, progress_low, error)
        seeds = sorted(set(int(v) for v in r["terrain_seed"]))
        per_map = ", ".join(f"{s}: {_fraction(r['survived'][r['terrain_seed'] == s]):.3g}" for s in seeds)
        plane = _is_plane(terrain)
        groups.append({
            "terrain": terrain, "seen_in_training": seen, "maps": "plane" if plane else ", ".join(map(str, seeds)),
            # provenance: the maps evaluated, and those the run also trained on (in sample)
            "map_seeds": [] if plane else seeds,
            "in_sample_maps": [s for s in seeds if seen and not plane and s == env_cfg.terrain_seed],
            "robots": robots, "headings": "+x / -x" if features else "random",
            "survived": survival, "survival_low": survival_low, "survival_high": survival_high,
            "progress": progress, "progress_low": progress_low, "progress_high": progress_high,
            "tracking_error_mps": error, "vx_error_mps": _mean(r["error_vx"]),
            "abs_yaw_rate_radps": _mean(r["yaw_rate"]),
            "distance_m": _median(np.where(r["survived"], r["distance_m"], np.nan)),
            "features_crossed": _median(r["features_crossed"]),
            "stepping_frequency_hz": _median(r["frequency"]), "foot_slip_mps": _median(r["slip"]),
            "survival_per_map": per_map if len(seeds) > 1 else "", "skill_met": met,
        })
        mean_vx.append(_masked_mean(r["vx_series"], r["alive_series"], axis=1))
        for key in ("features_crossed", "terrain_seed", "heading_rad", "distance_m", "survived", "progressed"):
            series[f"{terrain}/{key}"] = r[key]  # per robot
    by_name = {row["terrain"]: row for row in groups}
    unseen = [row for row in groups if not row["seen_in_training"]]
    summary = {  # v1 (bench/pipeline_bench.py reads them)
        "survival_unseen_terrains": _mean([row["survived"] for row in unseen]),
        "tracking_error_unseen_mps": _mean([row["tracking_error_mps"] for row in unseen]),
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


def _seeds_text(env_cfg: EnvConfig, terrain_seeds: Sequence[int]) -> str:
    text = (f"Maps: terrain seeds {', '.join(map(str, terrain_seeds))} (the robots of a terrain spread over them as "
            f"evenly as they go; a plane ground has none); training built its maps from terrain seed "
            f"{env_cfg.terrain_seed}")
    if env_cfg.terrain_seed in terrain_seeds:
        return text + f" - ONE OF THESE: seed {env_cfg.terrain_seed} is not out of sample. "
    return text + ", so every map here is out of sample; slopes20 has its own draw, not the slopes map scaled. "


def _terrain_definitions(env_cfg: EnvConfig, envs_per_terrain: int | None, terrain_seeds: Sequence[int], speed: float,
                         duration_s: float, accelerate_s: float, trained_on: Sequence[str], unseen: Sequence[str]) -> str:
    targets = "; ".join(f"{label}: survival_low >= {t.survival:g}, progress_low >= {t.progress:g}, tracking error "
                        f"<= {t.tracking_error_mps:g} m/s" for label, t in (("training terrains", TRAINING_SKILL),
                                                                            ("unseen terrains", UNSEEN_SKILL)))
    return (f"{_robots_text(envs_per_terrain)}, forward command {speed:g} m/s for {duration_s:g} s; the "
            f"first {accelerate_s:g} s after the command are excluded from the errors. "
            f"{_seeds_text(env_cfg, terrain_seeds)}"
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
            "(the maps evaluated) and in_sample_maps (those the run also trained on). v1 keys (survival_unseen_terrains: the mean survival of the unseen terrains, ..._survived, "
            "..._tracking_error_mps) come from the same rollouts.")


def plot_terrains(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b, c) = _figure(3)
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
    return _save(fig, out_dir, r.name)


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
    run=terrain_traversal, plot=plot_terrains,
)


# ============================================================================ breaking points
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
            for terrain_seed, n in _maps(terrain, robots_per_speed, terrain_seeds):
                vx = np.repeat(np.asarray(speeds, dtype=float), n)  # speed-major: each speed heads +x / -x half each
                yaw = np.tile(_alternating(n), len(speeds))
                trace, settle, ground = _traverse(controller, env_cfg, seed, terrain, terrain_seed,
                                                  _commands(vx, len(vx)), yaw, duration_s=duration_s, settle_s=settle_s)
                batches.append(_per_robot(trace, settle, accelerate_s, ground, _features(terrain)))
                if len(batches) == 1:
                    rung_episodes.append(trace.episode(0, f"breaking_points/{ladder}"))
            r = _pool(batches)
            for j, speed in enumerate(speeds):
                sel = np.isclose(r["speed_mps"], speed)
                survival[i, j], low[i, j], high[i, j] = _share(r["survived"][sel])
                progress, progress_low, progress_high = _share(r["progressed"][sel])
                progressed[i, j] = progress
                rows.append({
                    "ladder": ladder, "level": level * scale, "unit": LADDERS[ladder][1], "speed_mps": speed,
                    "robots": int(sel.sum()), "maps": ", ".join(map(str, sorted(set(r["terrain_seed"][sel].tolist())))),
                    "survived": survival[i, j], "survival_low": low[i, j], "survival_high": high[i, j],
                    "progress": progress, "progress_low": progress_low, "progress_high": progress_high,
                    "tracking_error_mps": _mean(r["error_xy"][sel]),
                    "features_crossed": _median(r["features_crossed"][sel]),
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
            f"the features from the level spot nearest a random spawn point. {_seeds_text(env_cfg, terrain_seeds)}"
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
    fig, axes = _figure(max(1, len(ladders)))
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
    return _save(fig, out_dir, r.name)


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

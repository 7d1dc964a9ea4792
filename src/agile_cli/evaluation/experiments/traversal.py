"""Walking a batch of robots across a terrain's maps, shared by the terrains experiment and the
breaking points: the robots spread over the evaluation maps, spawned at level spots heading
across the features (ramps vary along x), one rollout per map, and every robot's numbers
(survival, progress, tracking, features crossed, stepping, slip).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.state_edits import hold_trunk
from agile_cli.env.terrain import PERIOD, SAMPLE_RESOLUTION, ground_height, make_ground, parse_terrain, wrap_xy
from agile_cli.control.batched import Controller
from agile_cli.evaluation.experiments.protocol import in_start_frame, settle_at_zero
from agile_cli.evaluation.experiments.result import fraction_true, masked_mean, wilson_interval
from agile_cli.evaluation.rollout import Rollout, Trace
from agile_cli.evaluation.signals import slip_speed, stepping_frequency, tracking_errors
from agile_cli.robot.a1 import Ground


PROGRESS_SHARE = 0.8  # a robot progresses when it covers this share of the commanded distance
STEP_EDGE_RISE = 0.05  # m: a step edge counts as crossed from this rise (the training steps' 5 cm)


# The robot's footprint around the trunk centre, for level spawn spots: the feet stand at
# x +-0.18 m, y +-0.13 m (plus their 2 cm radius and a margin).
FOOTPRINT_HALF_M = (0.25, 0.17)
LEVEL_SHARE = 0.05  # spawn spots: the most level 5% of the ground ...
LEVEL_TOLERANCE_M = 0.005  # ... or every spot whose footprint spans at most 5 mm, if more


def features_of(terrain: str) -> str | None:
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


def features_crossed(trace: Trace, start: int, ground: Ground, kind: str) -> np.ndarray:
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
def traverse(controller: Controller, env_cfg: EnvConfig, seed: int, terrain: str, terrain_seed: int,
              command: np.ndarray, yaw: np.ndarray | None, *, duration_s: float, settle_s: float
              ) -> tuple[Trace, int, Ground]:
    """One batch on map `terrain_seed` of `terrain`: spawn (heading `yaw` from level spots, or
    the env's random spawn for None), settle at zero command, hold `command` (N, 3)."""
    cfg = env_cfg.model_copy(deep=True)
    cfg.terrain_seed = terrain_seed
    rollout = Rollout(controller, cfg, len(command), seed, duration_s=settle_s + duration_s, terrain=terrain)
    if yaw is not None:
        _head_across(rollout, yaw)
    settle = settle_at_zero(rollout, settle_s)
    rollout.set_command(command)
    for _ in range(rollout.steps_for(duration_s)):
        rollout.step()
    trace, ground = rollout.trace(), rollout.sim.ground
    rollout.close()
    return trace, settle, ground


def per_robot(trace: Trace, settle: int, accelerate_s: float, ground: Ground, features: str | None) -> dict[str, np.ndarray]:
    """Every robot's numbers of one batch (arrays over robots last)."""
    measured = slice(settle + int(round(accelerate_s / trace.dt)), trace.steps)
    alive = trace.alive[measured]
    v, c = trace.lin_vel[measured], trace.command[measured]
    error_xy, _ = tracking_errors(v, trace.ang_vel[measured], alive, c)  # a fallen robot: standing still
    window = trace.physics_window(measured.start, trace.steps)
    contact, survived = trace.foot_contact[window], trace.survived
    start = settle - 1  # the state at the command's start
    distance = in_start_frame(trace.position[-1:], trace.position[start, :, :2], trace.yaw[start])[0, :, 0]
    commanded = trace.command[settle:, :, 0].sum(axis=0) * trace.dt  # m, along the starting heading
    crossed = (features_crossed(trace, start, ground, features) if features
               else np.full(trace.command.shape[1], np.nan))
    return {
        "speed_mps": trace.command[-1, :, 0], "survived": survived,
        "progressed": survived & (distance >= PROGRESS_SHARE * commanded),
        "distance_m": distance, "features_crossed": crossed,
        "error_xy": error_xy, "error_vx": np.abs(np.where(alive, v[..., 0], 0.0) - c[..., 0]).mean(axis=0),
        "yaw_rate": masked_mean(np.abs(trace.ang_vel[measured, :, 2]), alive, axis=0),
        "frequency": np.where(survived, stepping_frequency(contact, trace.physics_dt), np.nan),
        "slip": np.where(survived, slip_speed(contact, trace.foot_vel[window][..., :2]), np.nan),
        "terrain_seed": np.full(trace.command.shape[1], trace.terrain_seed), "heading_rad": trace.yaw[start],
        "vx_series": trace.lin_vel[start:, :, 0], "alive_series": trace.alive[start:],  # (T, N)
    }


def pooled(batches: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The per-robot numbers of several batches as one (robots concatenated)."""
    return {key: np.concatenate([b[key] for b in batches], axis=-1) for key in batches[0]}


def share_with_interval(mask: np.ndarray) -> tuple[float, float, float]:
    """Share of True, with its Wilson 95% interval."""
    low, high = wilson_interval(int(np.sum(mask)), int(np.size(mask)))
    return fraction_true(mask), low, high


def is_plane(terrain: str) -> bool:
    """A plane ground: the same whatever the seed (flat, slippery, soft)."""
    return make_ground(terrain, 0).kind == "plane"


def maps_for(terrain: str, robots: int, terrain_seeds: Sequence[int]) -> list[tuple[int, int]]:
    """(terrain seed, robots) per batch: the robots spread over the maps as evenly as they go;
    a plane ground has no map (one batch)."""
    if is_plane(terrain):
        return [(terrain_seeds[0], robots)]
    counts = [len(part) for part in np.array_split(np.arange(robots), len(terrain_seeds))]
    return [(s, k) for s, k in zip(terrain_seeds, counts) if k > 0]


def alternating_headings(n: int) -> np.ndarray:
    """Headings +x, -x, +x, ... (half each)."""
    return np.where(np.arange(n) % 2 == 0, 0.0, np.pi)


def maps_text(env_cfg: EnvConfig, terrain_seeds: Sequence[int]) -> str:
    text = (f"Maps: terrain seeds {', '.join(map(str, terrain_seeds))} (the robots of a terrain spread over them as "
            f"evenly as they go; a plane ground has none); training built its maps from terrain seed "
            f"{env_cfg.terrain_seed}")
    if env_cfg.terrain_seed in terrain_seeds:
        return text + f" - ONE OF THESE: seed {env_cfg.terrain_seed} is not out of sample. "
    return text + ", so every map here is out of sample; slopes20 has its own draw, not the slopes map scaled. "

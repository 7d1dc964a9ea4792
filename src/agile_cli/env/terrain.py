"""Grounds for training and evaluation, generated from a seed.

Every terrain is periodic with period `PERIOD` metres in x and y, and the env wraps each
robot's horizontal position into [-PERIOD/2, PERIOD/2) between control steps. The robot
therefore walks on an endless field while the ground stays small enough to give every
environment its own model copy (needed for per-environment randomization). The ground
extends `MARGIN` beyond the period so feet never reach its edge. Every uneven ground is
static boxes, never a MuJoCo height field (see `robot.a1.Ground`).

Training terrains (paper Fig. 5C): flat, slopes (ramps with inclinations spread evenly over
0-15 deg), steps (every rise 5 cm); beyond the paper, cobbles (uneven ground for training:
25 cm stones, tops +-4 cm; the rough generator with other stone sizes and height spreads, so
that the evaluation's rough stays out of distribution).
Evaluation-only terrains, never used in training: rough (gravel-like: 10 cm stones, tops
+-2 cm), tiles (low friction), soft, slopes20 (every ramp 15-20 deg: steeper than training's
steepest), slippery.

Training builds its maps from `EnvConfig.terrain_seed` (0 by default); the evaluation's
terrain experiments build theirs from `EVALUATION_TERRAIN_SEEDS`, disjoint from it, so no
evaluated map is one the policy trained on. slopes20 has its own draw (`SLOPES20_STREAM`),
never the slopes map of the same seed with its angles scaled by 20/15.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from agile_cli.choices import TERRAINS
from agile_cli.robot.a1 import Ground

PERIOD = 8.0  # m
MARGIN = 1.0  # m beyond the period on every side
ROUGH_CELL = 0.1  # m, side of a stone of the rough terrain
COBBLE_CELL = 0.25  # m, side of a stone of the cobbles (training) terrain: 1,600 boxes, not rough's 10,000
SAMPLE_RESOLUTION = 0.05  # m, spacing of the surface samples in `Ground.heights` (spawn heights)
BELOW = 0.05  # m, how far blocks and stones reach below their lowest surface: nothing slips under an edge

# A training terrain may name its difficulty: "slopes:5" (inclinations up to 5 deg),
# "steps:0.02" (rises of 2 cm); plain "slopes" and "steps" are the paper's 15 deg and 5 cm.
GRADED_TERRAINS: tuple[str, ...] = ("slopes", "steps")

# The evaluation's maps: three per seeded terrain, none of them a training map (training uses
# EnvConfig.terrain_seed, 0 by default; a run trained on one of these seeds is not evaluated
# out of sample, and the terrain experiment's report says so).
EVALUATION_TERRAIN_SEEDS: tuple[int, ...] = (101, 102, 103)
# slopes20 draws its ramps from SeedSequence([seed, SLOPES20_STREAM]), not from the seed itself:
# with the slopes generator's own stream its map was the slopes map of that seed (the training
# map at seed 0) with every angle scaled by 20/15.
SLOPES20_STREAM = 20
SLOPES20_MAX_DEG = 20.0  # slopes20's ramps: from the training slopes' steepest to this


@dataclass(frozen=True)
class TerrainParams:
    """Knobs of the generators (defaults match the paper's description)."""

    max_slope_deg: float = 15.0
    step_height: float = 0.05
    step_size: tuple[float, float] = (0.4, 1.0)  # m, side length of a step block
    rough_amplitude: float = 0.02  # m, gravel-like bumps (tops of 10 cm stones, see `_rough`)
    cobble_amplitude: float = 0.04  # m, the cobbles' bumps (tops of 25 cm stones)
    tile_size: float = 1.0
    tile_friction: tuple[float, float] = (0.15, 0.35)
    slippery_friction: float = 0.2


def _grid(resolution: float) -> np.ndarray:
    """Sample coordinates covering [-PERIOD/2 - MARGIN, PERIOD/2 + MARGIN]."""
    half = PERIOD / 2 + MARGIN
    n = int(round(2 * half / resolution)) + 1
    return np.linspace(-half, half, n)


def _ramp_profile(rng: np.random.Generator, max_slope_deg: float, ramp_length: float,
                  min_slope_deg: float = 0.0) -> np.ndarray:
    """Heights at the ends of the ramps of one period (n_ramps + 1 values, the first at
    the start of the period), lowest 0; see `_slopes`."""
    n_ramps = int(round(PERIOD / ramp_length))
    pairs = n_ramps // 2
    strata = (max_slope_deg - min_slope_deg) / pairs
    angles = min_slope_deg + (np.arange(pairs) + rng.uniform(0.0, 1.0, size=pairs)) * strata
    grades = np.tan(np.radians(np.concatenate([angles, rng.permutation(angles)])))
    signs = np.concatenate([np.ones(pairs), -np.ones(n_ramps - pairs)])
    order = rng.permutation(n_ramps)
    corners = np.concatenate([[0.0], np.cumsum(signs[order] * grades[order] * ramp_length)])
    return corners - corners.min()


def _slopes(rng: np.random.Generator, max_slope_deg: float, ramp_length: float = 0.5,
            resolution: float = SAMPLE_RESOLUTION, min_slope_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Continuous slopes (Fig. 5C): ramps `ramp_length` long across x, one plane each, whose
    inclinations are spread evenly over [min_slope_deg, max_slope_deg].

    Half the ramps go up and half go down, with the same set of angles, so the profile
    closes over the period. The angles are stratified (one uniform draw in each of
    PERIOD / ramp_length / 2 equal bins of [0, max]) and shuffled, so every seed spans the
    whole range: the inclination of a random point is uniform on [0, max_slope_deg].
    Robots spawn with random headings, so they climb these ramps at every angle.
    Returns the surface sampled on the grid (rows along y) and one tilted box per ramp.
    """
    corners = _ramp_profile(rng, max_slope_deg, ramp_length, min_slope_deg)
    ends = np.arange(len(corners)) * ramp_length  # along the period, [0, PERIOD]
    xs = _grid(resolution)
    profile = np.interp(np.mod(xs + PERIOD / 2, PERIOD), ends, corners)
    half = PERIOD / 2 + MARGIN
    thickness = 0.1  # half thickness of a ramp's box: its top face is the ramp
    boxes = []
    for offset in (-PERIOD, 0.0, PERIOD):
        for i in range(len(corners) - 1):
            x0, x1 = ends[i] - PERIOD / 2 + offset, ends[i + 1] - PERIOD / 2 + offset
            if x1 < -half or x0 > half:
                continue
            dz = corners[i + 1] - corners[i]
            theta = np.arctan2(dz, ramp_length)
            normal = np.array([-np.sin(theta), np.cos(theta)])  # (x, z) of the top face's normal
            cx, cz = np.array([(x0 + x1) / 2, (corners[i] + corners[i + 1]) / 2]) - thickness * normal
            length = np.hypot(ramp_length, dz)
            # a little longer than the ramp, so neighbours overlap below the surface, no cracks
            boxes.append([cx, 0.0, cz, length / 2 + 0.005, half, thickness, -theta])
    return np.tile(profile, (len(xs), 1)), np.array(boxes)


def _step_blocks(rng: np.random.Generator, size: tuple[float, float], height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Irregular steps (Fig. 5C) over one period: block edges along x and y (random side
    lengths in `size`) and each block's level, 0 or `height` (a fair coin), so every step
    edge rises exactly `height` (the paper's "the height is 5 cm"), or is level."""
    def edges() -> np.ndarray:
        cuts = [0.0]
        while cuts[-1] < PERIOD - size[0]:
            cuts.append(cuts[-1] + rng.uniform(*size))
        cuts[-1] = PERIOD  # last block absorbs the remainder
        return np.array(cuts)

    ex, ey = edges(), edges()
    return ex, ey, height * rng.integers(0, 2, size=(len(ey) - 1, len(ex) - 1))


def _periodic_blocks(rng: np.random.Generator, size: tuple[float, float], height: float,
                     resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """The steps sampled on the grid (rows along y), and one box per raised block (over a
    plane at 0), repeated to cover the margin."""
    ex, ey, levels = _step_blocks(rng, size, height)
    xs = _grid(resolution)
    ix = np.searchsorted(ex, np.mod(xs + PERIOD / 2, PERIOD), side="right") - 1
    iy = np.searchsorted(ey, np.mod(xs + PERIOD / 2, PERIOD), side="right") - 1
    half = PERIOD / 2 + MARGIN
    boxes = []
    for oy in (-PERIOD, 0.0, PERIOD):
        for ox in (-PERIOD, 0.0, PERIOD):
            for r in range(len(ey) - 1):
                for c in range(len(ex) - 1):
                    level = levels[r, c]
                    x0, x1 = max(ex[c] - PERIOD / 2 + ox, -half), min(ex[c + 1] - PERIOD / 2 + ox, half)
                    y0, y1 = max(ey[r] - PERIOD / 2 + oy, -half), min(ey[r + 1] - PERIOD / 2 + oy, half)
                    if level <= 0 or x1 <= x0 or y1 <= y0:
                        continue
                    boxes.append([(x0 + x1) / 2, (y0 + y1) / 2, (level - BELOW) / 2,
                                  (x1 - x0) / 2, (y1 - y0) / 2, (level + BELOW) / 2, 0.0])
    return levels[np.ix_(iy, ix)], np.array(boxes).reshape(-1, 7)


def _rough(rng: np.random.Generator, amplitude: float, cell: float = ROUGH_CELL) -> tuple[np.ndarray, np.ndarray]:
    """Gravel-like ground: a grid of flat-topped stones (boxes) `cell` wide whose tops are
    uniform bumps of +-`amplitude`, lightly smoothed (each top the mean of four draws shared
    with its neighbours). Returns the tops sampled on the 5 cm grid (rows along y; a sample on
    an edge reads either stone, which spawn heights tolerate) and the boxes.

    Boxes, not a height field: on MuJoCo's height-field collider the A1's 2 cm feet sink in
    (mujoco#2883). Measured with the composite controller of a default pipeline run, 32 robots
    at 1 m/s for 8 s: on a height field of 0.1 mm bumps 16% survived, on the plane 100%; the
    rough height field this replaced (5 cm resolution) let 9% survive, which measured the
    collider, not the policy. 10 cm cells: 10,000 boxes cost ~5x the plane's physics step
    (199 vs 39 us per step, one robot) and 0.3 s to compile; 5 cm cells would need 40,000."""
    n = int(round(PERIOD / cell))
    draws = rng.uniform(-amplitude, amplitude, size=(n, n))
    tops = (draws + np.roll(draws, 1, 0) + np.roll(draws, 1, 1) + np.roll(np.roll(draws, 1, 0), 1, 1)) / 4
    def stone(coordinate: np.ndarray) -> np.ndarray:  # index of the stone under it; the period repeats exactly
        return np.mod(np.floor((coordinate + PERIOD / 2) / cell).astype(int), n)

    half = PERIOD / 2 + MARGIN
    centres = -half + (np.arange(int(round(2 * half / cell))) + 0.5) * cell
    top = tops[np.ix_(stone(centres), stone(centres))]
    x, y = np.meshgrid(centres, centres)
    bottom = -amplitude - BELOW
    boxes = np.stack([x.ravel(), y.ravel(), ((top + bottom) / 2).ravel(), np.full(x.size, cell / 2),
                      np.full(x.size, cell / 2), ((top - bottom) / 2).ravel(), np.zeros(x.size)], axis=1)
    samples = stone(_grid(SAMPLE_RESOLUTION))
    return tops[np.ix_(samples, samples)], boxes


MIX_SEPARATOR = "+"  # "slopes+steps+cobbles": one batch of those terrains (see `mixed_terrains`)


def mixed_terrains(entry: str) -> tuple[str, ...]:
    """The terrains of a curriculum entry: "slopes+steps" -> ("slopes", "steps"), "steps" ->
    ("steps",); each part as `parse_terrain` reads it ("slopes:5+steps": 5 deg slopes and the
    full steps). ValueError for a bad part or one named twice."""
    parts = tuple(entry.split(MIX_SEPARATOR))
    if len(parts) > 1 and not all(parts):
        raise ValueError(f"terrain mix {entry!r} has an empty part")
    for part in parts:
        parse_terrain(part)
    if len(set(parts)) < len(parts):
        raise ValueError(f"terrain mix {entry!r} names a terrain twice")
    return parts


def parse_terrain(name: str) -> tuple[str, float | None]:
    """"slopes:5" -> ("slopes", 5.0); "flat" -> ("flat", None). ValueError for a bad name."""
    base, sep, level = name.partition(":")
    if base not in TERRAINS:
        raise ValueError(f"unknown terrain {base!r}; choose one of {', '.join(TERRAINS)}")
    if not sep:
        return base, None
    if base not in GRADED_TERRAINS:
        raise ValueError(f"terrain {base!r} takes no difficulty (only {', '.join(GRADED_TERRAINS)} do)")
    try:
        value = float(level)
    except ValueError:
        raise ValueError(f"terrain {name!r}: difficulty {level!r} is not a number") from None
    if value <= 0:
        raise ValueError(f"terrain {name!r}: difficulty must be positive")
    return base, value


def level_terrain(name: str, level: int, levels: int, params: TerrainParams = TerrainParams()) -> str:
    """The graded ground of level `level` (0-based) of `levels` of terrain `name`: its full
    difficulty (the paper's 15 deg, 5 cm) times (level + 1) / levels, e.g. ("steps", 1, 4)
    -> "steps:0.025" (see `env.config.TerrainLevels`). One level: the terrain as it is, any terrain."""
    if levels == 1:
        return name
    top = {"slopes": params.max_slope_deg, "steps": params.step_height}[name]
    return f"{name}:{top * (level + 1) / levels:g}"


def make_ground(name: str, seed: int, params: TerrainParams = TerrainParams()) -> Ground:
    """The ground called `name` (optionally with its difficulty, see `parse_terrain`),
    generated deterministically from `seed`."""
    name, level = parse_terrain(name)
    if level is not None:  # the graded variants of the training terrains
        if name == "slopes":
            params = dataclasses.replace(params, max_slope_deg=level)
        else:
            params = dataclasses.replace(params, step_height=level)
    rng = np.random.default_rng(seed)
    half = PERIOD / 2 + MARGIN
    if name == "flat":
        return Ground(kind="plane")
    if name == "slippery":
        return Ground(kind="plane", friction=params.slippery_friction)
    if name == "soft":
        # a compliant contact (long time constant, low impedance at small depth): feet sink a few cm
        return Ground(kind="plane", solref=(0.08, 1.0), solimp=(0.2, 0.9, 0.05))
    if name == "slopes":
        heights, boxes = _slopes(rng, params.max_slope_deg)
        return Ground(kind="boxes", heights=heights, boxes=boxes, half_x=half, half_y=half)
    if name == "slopes20":  # its own draw (see SLOPES20_STREAM)
        # every ramp steeper than training's steepest (15-20 deg, not 0-20: 12 of 16 ramps of
        # a 0-20 spread were training ground), so the terrain tests what its name says
        heights, boxes = _slopes(np.random.default_rng(np.random.SeedSequence([seed, SLOPES20_STREAM])),
                                 SLOPES20_MAX_DEG, min_slope_deg=params.max_slope_deg)
        return Ground(kind="boxes", heights=heights, boxes=boxes, half_x=half, half_y=half)
    if name == "steps":
        heights, boxes = _periodic_blocks(rng, params.step_size, params.step_height, SAMPLE_RESOLUTION)
        return Ground(kind="boxes", heights=heights, boxes=boxes, with_plane=True, half_x=half, half_y=half)
    if name == "cobbles":  # a training ground: the rough generator with larger stones and spread
        heights, boxes = _rough(rng, params.cobble_amplitude, COBBLE_CELL)
        return Ground(kind="boxes", heights=heights, boxes=boxes, half_x=half, half_y=half)
    if name == "rough":
        heights, boxes = _rough(rng, params.rough_amplitude)
        return Ground(kind="boxes", heights=heights, boxes=boxes, half_x=half, half_y=half)
    if name == "tiles":
        n = int(round(2 * half / params.tile_size))
        base = rng.uniform(*params.tile_friction, size=(int(PERIOD / params.tile_size),) * 2)
        idx = np.mod(np.arange(n) - int(MARGIN / params.tile_size), base.shape[0])
        return Ground(kind="tiles", tile_friction=base[np.ix_(idx, idx)], half_x=half, half_y=half)
    raise ValueError(f"terrain: unknown terrain {name!r}; choose one of {', '.join(TERRAINS)}")


def ground_height(ground: Ground, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Ground height under the points (x, y), vectorized (bilinear between the 5 cm samples
    of `ground.heights`; spawn heights need no more)."""
    x = np.asarray(x, dtype=float)
    if ground.heights is None:
        return np.zeros_like(x)
    h = np.asarray(ground.heights)
    nrow, ncol = h.shape
    u = (np.asarray(x) + ground.half_x) / (2 * ground.half_x) * (ncol - 1)
    v = (np.asarray(y) + ground.half_y) / (2 * ground.half_y) * (nrow - 1)
    u = np.clip(u, 0, ncol - 1.000001)
    v = np.clip(v, 0, nrow - 1.000001)
    c0, r0 = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - c0, v - r0
    return (
        h[r0, c0] * (1 - fu) * (1 - fv)
        + h[r0, c0 + 1] * fu * (1 - fv)
        + h[r0 + 1, c0] * (1 - fu) * fv
        + h[r0 + 1, c0 + 1] * fu * fv
    )


def wrap_xy(xy: np.ndarray) -> np.ndarray:
    """Horizontal positions wrapped into one period (the terrain repeats exactly)."""
    return np.mod(xy + PERIOD / 2, PERIOD) - PERIOD / 2

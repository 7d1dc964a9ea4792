"""Grounds for training and evaluation, generated from a seed.

Every terrain is periodic with period `PERIOD` metres in x and y, and the env wraps each
robot's horizontal position into [-PERIOD/2, PERIOD/2) between control steps. The robot
therefore walks on an endless field while the height field stays small enough to give
every environment its own model copy (needed for per-environment randomization). The
height field extends `MARGIN` beyond the period so feet never reach its edge.

Training terrains (paper Fig. 5C): flat, slopes (random 0-15 deg), steps (5 cm).
Evaluation-only terrains, never used in training: rough (gravel-like), tiles (low
friction), soft, slopes20, slippery.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agile_cli.robot.a1 import Ground

PERIOD = 8.0  # m
MARGIN = 1.0  # m beyond the period on every side

TRAINING_TERRAINS: tuple[str, ...] = ("flat", "slopes", "steps")
EVALUATION_TERRAINS: tuple[str, ...] = ("rough", "tiles", "soft", "slopes20", "slippery")
TERRAINS: tuple[str, ...] = TRAINING_TERRAINS + EVALUATION_TERRAINS


@dataclass(frozen=True)
class TerrainParams:
    """Knobs of the generators (defaults match the paper's description)."""

    max_slope_deg: float = 15.0
    step_height: float = 0.05
    step_size: tuple[float, float] = (0.4, 1.0)  # m, side length of a step block
    rough_amplitude: float = 0.02  # m, gravel-like bumps
    tile_size: float = 1.0
    tile_friction: tuple[float, float] = (0.15, 0.35)
    slippery_friction: float = 0.2


def _grid(resolution: float) -> np.ndarray:
    """Sample coordinates covering [-PERIOD/2 - MARGIN, PERIOD/2 + MARGIN]."""
    half = PERIOD / 2 + MARGIN
    n = int(round(2 * half / resolution)) + 1
    return np.linspace(-half, half, n)


def _slopes(rng: np.random.Generator, max_slope_deg: float, resolution: float = 0.1) -> np.ndarray:
    """Smooth periodic hills: a few Fourier modes whose steepest point is max_slope_deg.

    Local slope angles then spread continuously between 0 and the maximum.
    """
    xs = _grid(resolution)
    x, y = np.meshgrid(xs, xs, indexing="xy")  # rows along y
    h = np.zeros_like(x)
    gx = np.zeros_like(x)
    gy = np.zeros_like(x)
    for _ in range(6):
        kx, ky = rng.integers(-3, 4, size=2)
        if kx == 0 and ky == 0:
            kx = 1
        amp = rng.uniform(0.3, 1.0) / np.hypot(kx, ky)
        phase = rng.uniform(0, 2 * np.pi)
        w = 2 * np.pi / PERIOD
        arg = w * (kx * x + ky * y) + phase
        h += amp * np.sin(arg)
        gx += amp * w * kx * np.cos(arg)
        gy += amp * w * ky * np.cos(arg)
    scale = np.tan(np.radians(max_slope_deg)) / np.max(np.hypot(gx, gy))
    return h * scale


def _periodic_blocks(rng: np.random.Generator, size: tuple[float, float], height: float, resolution: float) -> np.ndarray:
    """Irregular steps: a periodic grid of blocks of random size, heights in [0, height]."""
    def edges() -> np.ndarray:
        cuts = [0.0]
        while cuts[-1] < PERIOD - size[0]:
            cuts.append(cuts[-1] + rng.uniform(*size))
        cuts[-1] = PERIOD  # last block absorbs the remainder
        return np.array(cuts)

    ex, ey = edges(), edges()
    levels = rng.uniform(0.0, height, size=(len(ey) - 1, len(ex) - 1))
    xs = _grid(resolution)
    ix = np.searchsorted(ex, np.mod(xs + PERIOD / 2, PERIOD), side="right") - 1
    iy = np.searchsorted(ey, np.mod(xs + PERIOD / 2, PERIOD), side="right") - 1
    return levels[np.ix_(iy, ix)]


def _rough(rng: np.random.Generator, amplitude: float, resolution: float = 0.05) -> np.ndarray:
    """Gravel-like ground: periodic uniform bumps, lightly smoothed."""
    n = int(round(PERIOD / resolution))
    base = rng.uniform(-amplitude, amplitude, size=(n, n))
    base = (base + np.roll(base, 1, 0) + np.roll(base, 1, 1) + np.roll(np.roll(base, 1, 0), 1, 1)) / 4
    xs = _grid(resolution)
    idx = np.mod(np.round((xs + PERIOD / 2) / resolution).astype(int), n)
    return base[np.ix_(idx, idx)]


def make_ground(name: str, seed: int, params: TerrainParams = TerrainParams()) -> Ground:
    """The ground called `name`, generated deterministically from `seed`."""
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
        return Ground(kind="hfield", heights=_slopes(rng, params.max_slope_deg), half_x=half, half_y=half)
    if name == "slopes20":
        return Ground(kind="hfield", heights=_slopes(rng, 20.0), half_x=half, half_y=half)
    if name == "steps":
        h = _periodic_blocks(rng, params.step_size, params.step_height, 0.05)
        return Ground(kind="hfield", heights=h, half_x=half, half_y=half)
    if name == "rough":
        return Ground(kind="hfield", heights=_rough(rng, params.rough_amplitude), half_x=half, half_y=half)
    if name == "tiles":
        n = int(round(2 * half / params.tile_size))
        base = rng.uniform(*params.tile_friction, size=(int(PERIOD / params.tile_size),) * 2)
        idx = np.mod(np.arange(n) - int(MARGIN / params.tile_size), base.shape[0])
        return Ground(kind="tiles", tile_friction=base[np.ix_(idx, idx)], half_x=half, half_y=half)
    raise ValueError(f"terrain: unknown terrain {name!r}; choose one of {', '.join(TERRAINS)}")


def ground_height(ground: Ground, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Ground height under the points (x, y), vectorized (bilinear on a height field)."""
    x = np.asarray(x, dtype=float)
    if ground.kind != "hfield":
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

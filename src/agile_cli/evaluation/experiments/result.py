"""What an experiment is and returns, and the statistics helpers the experiments share.

An experiment's run function `(controller, env_cfg, seed, size knobs) -> ExperimentResult`
runs all its robots at once in one batch (the terrain experiment runs one batch per
terrain, because the ground is part of the MuJoCo model) and returns:
  summary   headline numbers (JSON-able scalars),
  groups    one row per group of robots (a speed, a terrain, a disturbance case),
  series    arrays for the plots,
  episodes  a few representative robots' full records (MCAP log, videos).

The `_`-prefixed helpers are internal to the experiments package.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agile_cli.evaluation.rollout import EpisodeLog
from agile_cli.jsonable import plain_json


@dataclass
class ExperimentResult:
    name: str
    title: str
    paper: str  # what the paper shows, one or two sentences
    definitions: str  # how this experiment's numbers are defined
    summary: dict[str, Any]
    groups: list[dict[str, Any]]
    series: dict[str, np.ndarray]
    episodes: list[EpisodeLog] = field(default_factory=list)
    easier: str = ""  # where this experiment is easier than the paper's (or differs), one sentence

    def metrics(self) -> dict[str, Any]:
        """The JSON-able part: title, summary and groups (NaN becomes null)."""
        return plain_json({"title": self.title, "summary": self.summary, "groups": self.groups})


TARGET_SETS = ("paper", "skills", "transfer")
"""What each set of targets tests (evaluation/targets.py gathers them):
  paper     the paper's simulation figures: speeds, tracking, pushes while standing, terrains survived;
  skills    skill beyond survival: per-terrain skill on out-of-sample ground by Wilson lower
            bounds, pushes while trotting, roll recovery, the worst command of a grid;
  transfer  the same controller on another description of the A1 and on the A1 motor with latency."""
LEGACY_SET_NAMES = {"v1": "paper", "v2": "skills"}  # the sets' names in results written before they had these


@dataclass(frozen=True)
class Target:
    """One target: a key of an experiment's summary (`RUN/evaluate/metrics.json`, or the metrics of
    the evaluation `variant`, a folder under `RUN/evaluate/`) against a bound, declared beside the
    experiment that measures it."""

    experiment: str
    key: str
    low: float | None = None  # value >= low
    high: float | None = None  # value <= high
    set: str = "paper"
    variant: str | None = None  # e.g. "a1-20ms": the evaluation on other motors or another robot description

    def __post_init__(self) -> None:
        if self.set not in TARGET_SETS:
            raise ValueError(f"target {self.name}: unknown set {self.set!r}; sets are {', '.join(TARGET_SETS)}")

    @property
    def name(self) -> str:
        return f"{self.experiment}.{self.key}" if self.variant is None else f"{self.variant}/{self.experiment}.{self.key}"

    @property
    def bound(self) -> str:
        if self.low is None and self.high is None:
            return "true"
        if self.low is not None and self.high is not None:
            return f"{self.low:g} to {self.high:g}"
        return f">= {self.low:g}" if self.low is not None else f"<= {self.high:g}"

    def met(self, value: Any) -> bool:
        if self.low is None and self.high is None:  # a flag the experiment computed
            return value is True
        if value is None or isinstance(value, bool) or (isinstance(value, float) and math.isnan(value)):
            return False
        return (self.low is None or value >= self.low) and (self.high is None or value <= self.high)


@dataclass(frozen=True)
class Experiment:
    """One experiment of the suite: its run function, its figure and the report's text.

    `definitions` depends on the run's size knobs, so the run function writes it; the rest
    of the text is fixed and lives here, and `result` stamps it on every result."""

    name: str  # the suite's key, the figure's file name, the key in metrics.json
    title: str
    paper: str  # what the paper shows, one or two sentences
    easier: str  # where this experiment is easier than the paper's (or differs), one sentence
    run: Callable[..., ExperimentResult]  # (controller, env_cfg, seed, **size knobs)
    plot: Callable[[ExperimentResult, Path], Path]  # draws <out_dir>/<name>.png, returns its path
    targets: tuple[Target, ...] = ()  # what the benches judge it by (evaluation/targets.py)

    def result(self, *, definitions: str, summary: dict[str, Any], groups: list[dict[str, Any]],
               series: dict[str, np.ndarray], episodes: list[EpisodeLog], paper: str | None = None) -> ExperimentResult:
        """The run's numbers with this experiment's name and text (`paper` if the run formats it)."""
        return ExperimentResult(name=self.name, title=self.title, paper=self.paper if paper is None else paper,
                                definitions=definitions, summary=summary, groups=groups, series=series,
                                episodes=episodes, easier=self.easier)


def finite_median(values: np.ndarray) -> float:
    """Median of the finite values; NaN if there are none."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else math.nan


def finite_mean(values: np.ndarray) -> float:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else math.nan


def masked_mean(values: np.ndarray, mask: np.ndarray, axis: int) -> np.ndarray:
    """Mean of `values` where `mask`, along `axis`; NaN where the mask is empty."""
    count = mask.sum(axis=axis)
    total = np.where(mask, values, 0.0).sum(axis=axis)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def masked_std(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Standard deviation over robots (axis 1) where `mask`; NaN where the mask is empty."""
    mean = masked_mean(values, mask, axis=1)
    return np.sqrt(np.maximum(masked_mean(values**2, mask, axis=1) - mean**2, 0.0))


def masked_max(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Maximum over time (axis 0) where `mask`; NaN where the mask is empty."""
    return np.where(mask.any(axis=0), np.where(mask, values, -np.inf).max(axis=0), np.nan)


def nanmedian_rows(values: np.ndarray) -> np.ndarray:
    """Median over axis 1 ignoring NaN; NaN for rows without any value (no warning)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(values, axis=1) if values.shape[1] else np.full(values.shape[0], np.nan)


def group_slices(num_groups: int, per_group: int) -> list[slice]:
    return [slice(g * per_group, (g + 1) * per_group) for g in range(num_groups)]


def fraction_true(mask: np.ndarray) -> float:
    return float(np.mean(mask)) if np.size(mask) else math.nan


Z_95 = 1.959963984540054  # two-sided 95% standard normal quantile


def wilson_interval(falls: int, tests: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion falls / tests (0, 1 when tests = 0)."""
    if tests == 0:
        return 0.0, 1.0
    p = falls / tests
    denom = 1.0 + z * z / tests
    center = (p + z * z / (2 * tests)) / denom
    half = z * math.sqrt(p * (1 - p) / tests + z * z / (4 * tests * tests)) / denom
    return max(0.0, center - half), min(1.0, center + half)

"""Data symmetry loss during training (paper: "Data Symmetry Loss Problem", Fig. 6).

What: for a set of training runs, the ratio of left to right data samples per epoch
(env-steps whose command points left, vy > 0, over those pointing right, vy < 0), the
mean of that ratio across seeds with a 95% confidence band, the training reward, and
how far and how early each run and each group of runs drifts away from a ratio of 1.0,
plus on which side the robots fell.

Why: the paper argues that a policy which happens to get better on one side survives
longer there, so that side's commands fill more of the training batch ("the strong
stronger"); with domain randomization the drift is smaller (Fig. 6A vs 6B). This module
groups runs and turns them into those numbers; `agile_cli.symmetry.fig6` draws them.

Runs are found by `run.compare.expand_run_paths` and read by `run.summary.load_run`,
whose epochs are `tracking.epochs.read_epoch_log`'s (a resumed or killed run is read
like one clean run as far as it got); the statistics are `agile_cli.symmetry.stats`.

Statistics (all definitions are also in the report's JSON under "definitions"):
* per run and epoch, a conservative 95% interval for the ratio: the left share
  p = L / (L + R) +- 1.96 * 0.5 / sqrt(n) over n independent robots, mapped to the
  ratio by p / (1 - p) (why it is conservative: `stats.run_ratio_interval`).
* per group and epoch, the mean ratio across seeds +- t(0.975, k - 1) * s / sqrt(k)
  (Student t over the k seeds that reached the epoch).
* first significant epoch: the first epoch from which the interval excludes 1.0 on
  the same side for `PERSIST_EPOCHS` epochs in a row; a single epoch outside is not
  enough because hundreds of epochs are tested.
* falls by side: totals, and the exact two-sided binomial (sign) test of "a fall is
  equally likely to be on the left as on the right" (p0 = 1/2). Commands are drawn
  left or right with equal probability at every reset, so a symmetric policy falls
  equally often on both sides; the exposure (samples per side) is itself an outcome
  of the asymmetry and is deliberately not conditioned on.

* drift size (`abs_log_ratio`): per seed, the mean of |ln(L/R)| over the second half of
  its epochs; per group, the mean over seeds with a 95% t interval. This measures how
  far the seeds drift whatever the direction: the paper's "the strong get stronger"
  predicts every seed drifts, each to its own side, which a group mean of L/R can hide.
* direction (`sign_consistency_p`): each seed's drift direction is the sign of its mean
  ln(L/R) over that half; two-sided binomial test that the directions agree more than a
  fair coin would (a shared direction points at the body, e.g. the A1's off-centre COM,
  rather than at the learning dynamics).
* between groups (`vs_<group>_p`): two-sided permutation test of the seeds'
  abs_log_ratio, group against group.
* mechanism (`weak_side_falls`): the seeds whose falls lean to the side their samples
  drift away from (drifting left, more falls on right commands, or the other way), with
  the two-sided binomial test against a coin. "The strong get stronger" says the weak
  side falls more and so fills less of the batch; exposure alone would put more falls on
  the side with more samples, so agreement is evidence against it.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from agile_cli.run.compare import config_differences, expand_run_paths
from agile_cli.run.layout import RunError
from agile_cli.run.summary import RunSummary, load_run
from agile_cli.symmetry.stats import (
    CONFIDENCE, MeanCI, binomial_sign_test, first_persistent_epoch, mean_ci, permutation_p_value, run_ratio_interval,
)

DEFAULT_GROUP_BY = "env.randomization.enabled"
GROUP_BY_NAME = "name"  # group by the sweep group in the run folder's name (<group>-s<seed>)
PERSIST_EPOCHS = 3
FINAL_REWARD_EPOCHS = 10  # a run's final reward: its mean reward per step over this many last epochs

# Config fields that may differ between runs of one group: the seed is what a group
# varies, and thread counts and logging settings change how a run executes, not what
# it learns. A field is ignored if its dotted name equals or starts with an entry + ".".
RUN_SPECIFIC_FIELDS = ("seed", "torch_threads", "env.threads", "log")

DEFINITIONS = {
    "ratio": "samples_left / samples_right per epoch: env-steps commanded left (vy > 0) over right (vy < 0)",
    "run_interval": "p = L/(L+R) +- 1.96*0.5/sqrt(n), n = robots x share of left/right steps (robots are "
                    "independent within an epoch; variance of a per-robot share <= 1/4), mapped by p/(1-p)",
    "group_interval": "mean over seeds +- t(0.975, k-1) * sd / sqrt(k), k = seeds that reached the epoch",
    "first_significant_epoch": f"first epoch from which the 95% interval excludes 1.0 on the same side "
                               f"for {PERSIST_EPOCHS} consecutive epochs",
    "final_ratio": "run: the ratio of its last epoch; group: at the last epoch every run of the group reached",
    "max_abs_log_ratio": "run: max over epochs of |ln ratio|; group: mean of its runs' values",
    "falls_p_value": "exact two-sided binomial test of falls_left vs falls_right with p0 = 1/2",
    "abs_log_ratio": "run: mean |ln ratio| over the second half of its epochs; group: mean over seeds with a 95% t interval",
    "sign_consistency_p": "two-sided binomial test (p0 = 1/2) of the seeds drifting left (mean ln ratio > 0 over "
                          "the second half) against those drifting right",
    "vs_<group>_p": "two-sided permutation test of the seeds' abs_log_ratio between this group and <group>",
    "weak_side_falls": "seeds with mean ln ratio > 0 and falls_right > falls_left, or < 0 and falls_left > falls_right, "
                       "of weak_side_seeds (seeds with a drift direction and unequal falls); weak_side_p: two-sided "
                       "binomial test (p0 = 1/2)",
    "falls_side": "a fall counts on the side of the command in force when it happened",
    "final_reward": f"run: mean reward per step over its last {FINAL_REWARD_EPOCHS} epochs; group: mean over "
                    f"seeds with a 95% t interval (did the policies learn to walk?)",
}


# Columns of `--csv`: one row per group and epoch, what Fig. 6 plots.
CSV_COLUMNS = ["group", "epoch", "runs", "ratio_mean", "ratio_low", "ratio_high", "reward_mean", "reward_low", "reward_high"]


# ------------------------------------------------------------------------ grouping


def config_field(config: dict[str, Any], dotted: str) -> Any:
    """The value of `a.b.c` in a nested config dict; KeyError if a part is missing."""
    node: Any = config
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(dotted)
        node = node[part]
    return node


def _run_specific(name: str) -> bool:
    return any(name == f or name.startswith(f + ".") for f in RUN_SPECIFIC_FIELDS)


def differing_fields(runs: Sequence[RunSummary]) -> dict[str, list[tuple[Path, Any]]]:
    """Config fields (other than run-specific ones) whose value is not the same in every run."""
    diff = config_differences([r.config for r in runs], missing="<missing>", ignore=_run_specific)
    return {name: list(zip((r.path for r in runs), values)) for name, values in diff.items()}


def _value_text(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


@dataclass
class RunGroup:
    group_by: str
    value: Any
    runs: list[RunSummary]

    @property
    def label(self) -> str:
        return str(self.value) if self.group_by == GROUP_BY_NAME else f"{self.group_by}={_value_text(self.value)}"


def group_runs(runs: Sequence[RunSummary], field: str = DEFAULT_GROUP_BY, allow_mixed: bool = False) -> list[RunGroup]:
    """Runs grouped by the value of config `field`, groups in ascending order of it.

    Runs of one group must share their config apart from `RUN_SPECIFIC_FIELDS`: a mean
    over seeds of different experiments would mean nothing. RunError names the
    differing fields unless `allow_mixed`, and a seed that two runs of a group share.
    """
    groups: dict[str, RunGroup] = {}
    for run in runs:
        if field == GROUP_BY_NAME:  # the sweep's group: the run folder's name without -s<seed>
            value = re.sub(r"-s\d+$", "", run.path.name)
        else:
            try:
                value = config_field(run.config, field)
            except KeyError:
                raise RunError(f"{run.path}: its config has no field {field!r} to group by") from None
            if isinstance(value, dict):
                raise RunError(f"--group-by {field}: a section of the config, not a field; group by one of its "
                                  f"fields ({', '.join(f'{field}.{k}' for k in list(value)[:4])}"
                                  f"{', ...' if len(value) > 4 else ''})")
        key = json.dumps(value, sort_keys=True)
        groups.setdefault(key, RunGroup(field, value, [])).runs.append(run)
    ordered = sorted(groups.values(), key=lambda g: (0, g.value, "") if isinstance(g.value, (int, float))
                     else (1, 0, json.dumps(g.value, sort_keys=True)))
    if not allow_mixed:
        for group in ordered:
            diff = differing_fields(group.runs)
            if diff:
                lines = [f"the runs of group {group.label} differ in config fields other than the seed:"]
                for name, values in list(diff.items())[:10]:
                    lines.append(f"  {name}: " + ", ".join(f"{path}={_value_text(v)}" for path, v in values))
                if len(diff) > 10:
                    lines.append(f"  ... and {len(diff) - 10} more fields")
                lines.append("group by one of them (--group-by FIELD), or pass --allow-mixed to average them anyway")
                raise RunError("\n".join(lines))
    for group in ordered:
        group.runs.sort(key=lambda r: (r.seed, str(r.path)))
        seen: dict[int, Path] = {}
        for run in group.runs:  # the same config and seed twice (a copy) would count one seed twice in every test
            if run.seed in seen and not allow_mixed:
                raise RunError(f"group {group.label} has seed {run.seed} twice: {seen[run.seed]} and {run.path}; "
                                  f"name each run once")
            seen[run.seed] = run.path
    return ordered


# ------------------------------------------------------------------------ per-run and per-group statistics


@dataclass
class RunStats:
    path: str
    seed: int
    status: str
    epochs: int
    sources: dict[str, int]
    final_epoch: int | None
    final_ratio: float | None
    max_abs_log_ratio: float | None
    first_significant_epoch: int | None
    falls_left: int
    falls_right: int
    falls_p_value: float
    abs_log_ratio: float | None  # mean |ln(L/R)| over the second half of the run's epochs
    log_ratio: float | None  # mean ln(L/R) over that half: its sign is the drift direction
    final_reward: float | None  # mean reward per step over the last FINAL_REWARD_EPOCHS epochs


def _side_of_one(interval: tuple[float, float] | None) -> int:
    """+1 if the interval lies above 1.0, -1 if below, 0 if it contains 1.0 or is undefined."""
    if interval is None:
        return 0
    return 1 if interval[0] > 1.0 else (-1 if interval[1] < 1.0 else 0)


def run_stats(run: RunSummary) -> RunStats:
    sides = [_side_of_one(run_ratio_interval(e.samples_left, e.samples_right, e.samples_none, run.num_envs))
             for e in run.epochs]
    logs = [abs(math.log(e.ratio)) for e in run.epochs if e.ratio]
    falls_left = sum(e.falls_left for e in run.epochs)
    falls_right = sum(e.falls_right for e in run.epochs)
    sources: dict[str, int] = {}
    for e in run.epochs:
        sources[e.source] = sources.get(e.source, 0) + 1
    last = run.epochs[-1] if run.epochs else None
    half = [math.log(e.ratio) for e in run.epochs[len(run.epochs) // 2:] if e.ratio]
    return RunStats(
        path=str(run.path), seed=run.seed, status=run.status, epochs=len(run.epochs), sources=sources,
        final_epoch=last.epoch if last else None, final_ratio=last.ratio if last else None,
        max_abs_log_ratio=max(logs) if logs else None,
        first_significant_epoch=first_persistent_epoch([e.epoch for e in run.epochs], sides, PERSIST_EPOCHS),
        falls_left=falls_left, falls_right=falls_right,
        falls_p_value=binomial_sign_test(falls_left, falls_left + falls_right),
        abs_log_ratio=_mean([abs(v) for v in half]),
        log_ratio=_mean(half),
        final_reward=_mean([e.mean_reward for e in run.epochs[-FINAL_REWARD_EPOCHS:] if e.mean_reward is not None]),
    )


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def _ci_dict(values: list[float]) -> dict[str, Any] | None:
    """Mean over seeds with its 95% t interval, as the JSON carries it (None without values)."""
    if not values:
        return None
    ci = mean_ci(values)
    return {"mean": ci.mean, "low": ci.low, "high": ci.high, "n": ci.n}


@dataclass
class Series:
    """Per-epoch mean across seeds with its band; lists aligned with `epoch`."""

    epoch: list[int] = field(default_factory=list)
    n: list[int] = field(default_factory=list)
    mean: list[float] = field(default_factory=list)
    low: list[float | None] = field(default_factory=list)
    high: list[float | None] = field(default_factory=list)

    def append(self, epoch: int, ci: MeanCI) -> None:
        self.epoch.append(epoch)
        self.n.append(ci.n)
        self.mean.append(ci.mean)
        self.low.append(ci.low)
        self.high.append(ci.high)


def _series(runs: Sequence[RunSummary], value) -> tuple[Series, dict[int, MeanCI]]:
    by_epoch: dict[int, list[float]] = {}
    for run in runs:
        for e in run.epochs:
            v = value(e)
            if v is not None:
                by_epoch.setdefault(e.epoch, []).append(v)
    series, cis = Series(), {}
    for epoch in sorted(by_epoch):
        cis[epoch] = mean_ci(by_epoch[epoch])
        series.append(epoch, cis[epoch])
    return series, cis


@dataclass
class GroupStats:
    label: str
    value: Any
    samples_per_epoch: list[int]
    runs: list[RunStats]
    ratio: Series
    reward: Series
    # every run's per-epoch ratio, for drawing the individual seeds
    run_ratios: list[dict[str, Any]]
    final_epoch: int | None
    final_ratio: MeanCI | None
    max_abs_log_ratio: float | None
    first_significant_epoch: int | None
    significant_runs: int
    falls_left: int
    falls_right: int
    falls_p_value: float
    abs_log_ratio: dict[str, Any] | None  # mean over seeds of their abs_log_ratio, 95% t interval
    drift_left: int  # seeds whose second half leans left (mean ln(L/R) > 0) ...
    drift_right: int  # ... and right
    sign_consistency_p: float  # two-sided binomial test of drift_left vs drift_right
    weak_side_falls: int  # seeds whose falls lean to the side they drift away from ...
    weak_side_seeds: int  # ... of the seeds with a direction and unequal falls
    weak_side_p: float  # two-sided binomial test of weak_side_falls of weak_side_seeds
    final_reward: dict[str, Any] | None  # mean over seeds of their final_reward, 95% t interval
    comparisons: dict[str, float | None] = field(default_factory=dict)  # other group -> permutation p


def group_stats(group: RunGroup) -> GroupStats:
    runs = [run_stats(r) for r in group.runs]
    ratio, ratio_cis = _series(group.runs, lambda e: e.ratio)
    reward, _ = _series(group.runs, lambda e: e.mean_reward)
    last_epochs = [r.epochs[-1].epoch for r in group.runs if r.epochs]
    final_epoch = min(last_epochs) if last_epochs else None
    logs = [r.max_abs_log_ratio for r in runs if r.max_abs_log_ratio is not None]
    falls_left, falls_right = sum(r.falls_left for r in runs), sum(r.falls_right for r in runs)
    drift = [r.abs_log_ratio for r in runs if r.abs_log_ratio is not None]
    leans = [r.log_ratio for r in runs if r.log_ratio is not None and r.log_ratio != 0.0]
    left, right = sum(v > 0 for v in leans), sum(v < 0 for v in leans)
    rewards = [r.final_reward for r in runs if r.final_reward is not None]
    # +1 where the falls lean right, -1 left; a seed drifting left (log ratio > 0) with +1 falls on its weak side
    leaning = [(r.log_ratio, (r.falls_right > r.falls_left) - (r.falls_right < r.falls_left)) for r in runs
               if r.log_ratio is not None and r.log_ratio != 0.0 and r.falls_left != r.falls_right]
    weak = sum((log_ratio > 0) == (falls_side > 0) for log_ratio, falls_side in leaning)
    return GroupStats(
        label=group.label, value=group.value,
        samples_per_epoch=sorted({r.samples_per_epoch for r in group.runs}),
        runs=runs, ratio=ratio, reward=reward,
        run_ratios=[{"path": str(r.path), "seed": r.seed, "epoch": [e.epoch for e in r.epochs],
                     "ratio": [e.ratio for e in r.epochs]} for r in group.runs],
        final_epoch=final_epoch, final_ratio=ratio_cis.get(final_epoch) if final_epoch is not None else None,
        max_abs_log_ratio=_mean(logs),
        first_significant_epoch=first_persistent_epoch(ratio.epoch, [ratio_cis[e].excludes(1.0) for e in ratio.epoch],
                                                       PERSIST_EPOCHS),
        significant_runs=sum(r.first_significant_epoch is not None for r in runs),
        falls_left=falls_left, falls_right=falls_right,
        falls_p_value=binomial_sign_test(falls_left, falls_left + falls_right),
        abs_log_ratio=_ci_dict(drift),
        drift_left=left, drift_right=right, sign_consistency_p=binomial_sign_test(left, left + right),
        weak_side_falls=weak, weak_side_seeds=len(leaning), weak_side_p=binomial_sign_test(weak, len(leaning)),
        final_reward=_ci_dict(rewards),
    )


def compare_groups(groups: list[GroupStats]) -> None:
    """Fill every group's `comparisons`: permutation p of its seeds' abs_log_ratio against
    each other group's."""
    values = {g.label: [r.abs_log_ratio for r in g.runs if r.abs_log_ratio is not None] for g in groups}
    for g in groups:
        g.comparisons = {other.label: permutation_p_value(values[g.label], values[other.label])
                         for other in groups if other is not g}


def _key(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", label).strip("_")


@dataclass
class SymmetryReport:
    group_by: str
    groups: list[GroupStats]

    def to_dict(self) -> dict[str, Any]:
        groups = []
        for g in self.groups:
            d = asdict(g)
            d.update({f"vs_{_key(label)}_p": p for label, p in g.comparisons.items()})
            groups.append(d)
        return {"group_by": self.group_by, "confidence": CONFIDENCE, "persist_epochs": PERSIST_EPOCHS,
                "definitions": DEFINITIONS, "groups": groups}

    def csv_rows(self) -> list[dict[str, Any]]:
        """One row per group and epoch with the `CSV_COLUMNS`."""
        rows = []
        for g in self.groups:
            reward = dict(zip(g.reward.epoch, zip(g.reward.mean, g.reward.low, g.reward.high)))
            for i, epoch in enumerate(g.ratio.epoch):
                r_mean, r_low, r_high = reward.get(epoch, (None, None, None))
                rows.append({"group": g.label, "epoch": epoch, "runs": g.ratio.n[i], "ratio_mean": g.ratio.mean[i],
                             "ratio_low": g.ratio.low[i], "ratio_high": g.ratio.high[i],
                             "reward_mean": r_mean, "reward_low": r_low, "reward_high": r_high})
        return rows


def build_report(arguments: Iterable[str], group_by: str = DEFAULT_GROUP_BY, allow_mixed: bool = False) -> SymmetryReport:
    """Load the runs named by `arguments` (paths or patterns), group them and compute everything."""
    runs = [load_run(p) for p in expand_run_paths(arguments)]
    groups = [group_stats(g) for g in group_runs(runs, group_by, allow_mixed)]
    compare_groups(groups)
    return SymmetryReport(group_by, groups)

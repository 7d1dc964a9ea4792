"""Fig. 6 of the paper ("Unbalanced data samples"): the left/right sample ratio during
training, one column per group of runs (6A: without domain randomization, 6B: with).

Top row: the mean ratio across seeds with its shaded 95% confidence band, each seed as
a thin line, and the unit value 1.0 dashed. Bottom row: the training reward per step,
mean and 95% band. Right: every seed's drift size |ln L/R| by group (beyond the paper). Epochs on the x axis; the label says how many samples one epoch is
(the paper's epoch is 98,304 env-steps; the laptop presets use fewer).

Drawn with matplotlib's Agg canvas directly (no pyplot), so it works without a display
and does not touch any global backend setting of the caller.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from agile_cli.symmetry.report import GroupStats, Series, SymmetryReport

RATIO_COLOR = "tab:blue"
REWARD_COLOR = "tab:green"


def _band(ax, series: Series, color: str) -> None:
    """Mean line and shaded band; epochs with a single run have no band."""
    ax.plot(series.epoch, series.mean, color=color, lw=1.8, label="mean over seeds")
    low = [float("nan") if v is None else v for v in series.low]
    high = [float("nan") if v is None else v for v in series.high]
    ax.fill_between(series.epoch, low, high, color=color, alpha=0.25, lw=0, label="95% CI")


def _epoch_label(group: GroupStats) -> str:
    samples = " or ".join(f"{n:,}" for n in group.samples_per_epoch)
    return f"epoch (1 epoch = {samples} env-steps)"


def _drift_panel(ax, report: SymmetryReport) -> None:
    """Per-seed |ln L/R| (mean over the second half of training) by group: the drift's
    size whatever its direction, seeds drifting left as up-triangles, right as down."""
    for x, group in enumerate(report.groups):
        for run in group.runs:
            if run.abs_log_ratio is None:
                continue
            marker = "^" if (run.log_ratio or 0) > 0 else "v"
            ax.scatter([x], [run.abs_log_ratio], marker=marker, color=RATIO_COLOR, s=36, alpha=0.8)
        size = group.abs_log_ratio
        if size is not None:
            low = size["mean"] - size["low"] if size["low"] is not None else 0.0
            high = size["high"] - size["mean"] if size["high"] is not None else 0.0
            ax.errorbar([x + 0.18], [size["mean"]], yerr=[[low], [high]], fmt="s", color="black", capsize=4, ms=5)
    ax.set_xticks(range(len(report.groups)), [g.label for g in report.groups], rotation=20, fontsize=8)
    ax.set_xlim(-0.5, len(report.groups) - 0.5)
    ax.set_ylim(bottom=0.0)
    ax.set_ylabel("|ln L/R| per seed (second half of training)")
    ax.set_title("drift size by group\n(^ left, v right; square: mean, 95% CI)", fontsize=10)
    ax.grid(alpha=0.3)


def plot_fig6(report: SymmetryReport, path: Path) -> Path:
    """Draw the report's groups as Fig. 6 and save a PNG at `path` (folders created)."""
    columns = len(report.groups)
    fig = Figure(figsize=(5.2 * columns + 3.6, 6.4), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, columns + 1, width_ratios=[1.0] * columns + [0.7])
    axes = [[fig.add_subplot(grid[row, column]) for column in range(columns)] for row in range(2)]
    for column in range(columns):
        axes[1][column].sharex(axes[0][column])
    _drift_panel(fig.add_subplot(grid[:, columns]), report)
    for row in axes:  # the same scales in every column, so A and B compare at a glance
        for ax in row[1:]:
            ax.sharey(row[0])
    for column, group in enumerate(report.groups):
        letter = chr(ord("A") + column)
        ratio_ax, reward_ax = axes[0][column], axes[1][column]
        for run in group.run_ratios:
            ratio_ax.plot(run["epoch"], [float("nan") if r is None else r for r in run["ratio"]],
                          color=RATIO_COLOR, lw=0.6, alpha=0.35)
        _band(ratio_ax, group.ratio, RATIO_COLOR)
        ratio_ax.axhline(1.0, color="black", ls="--", lw=1.0, label="1.0 (balanced)")
        ratio_ax.set_title(f"({letter}) {group.label}\n{len(group.runs)} seed{'s' if len(group.runs) != 1 else ''}",
                           fontsize=10)
        ratio_ax.set_ylabel("left / right data samples")
        ratio_ax.grid(alpha=0.3)
        _band(reward_ax, group.reward, REWARD_COLOR)
        reward_ax.set_ylabel("training reward per step")
        reward_ax.set_xlabel(_epoch_label(group))
        reward_ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        reward_ax.grid(alpha=0.3)
    # one ratio scale for every column, from 0 (a ratio is never negative; a t band over
    # few seeds can be) to the highest seed of any group: no seed's curve is cut off, and
    # the band of two or three seeds (t = 12.7 or 4.3) does not squash the curves flat
    tops = [r for g in report.groups for run in g.run_ratios for r in run["ratio"] if r is not None]
    axes[0][0].set_ylim(0.0, 1.05 * max([2.0, *tops]))  # the other columns share it (sharey above)
    axes[0][0].legend(loc="best", fontsize=8)
    fig.suptitle("Unbalanced data samples (Fig. 6): left = commanded vy > 0, right = vy < 0; "
                 "thin lines: seeds; shaded: 95% CI over seeds (t)", fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    return path

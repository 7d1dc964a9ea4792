"""Training curves of one or many runs in one figure (`agile runs plot`).

One panel per metric, one line per run (labelled by the run's folder name). The
curriculum stage's epochs, when a run has them, continue the train stage's on the same
axis. Vertical markers show where each run resumed (from its MCAP `/event` messages),
where its curriculum stage began, and each terrain transition.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; no display needed
import matplotlib.pyplot as plt  # noqa: E402

from agile_cli.tracking.manifest import MetricsLog  # noqa: E402
from agile_cli.tracking.mcap_log import McapLogError, read_run_log  # noqa: E402

DEFAULT_METRICS = ("mean_reward", "err_vx", "err_vy", "err_wz", "fall_rate", "left_right_ratio", "lr")
ALIASES = {"reward": "mean_reward", "falls": "fall_rate", "lr_ratio": "left_right_ratio"}
TITLES = {
    "mean_reward": "reward per step", "err_vx": "|vx - cmd| (m/s)", "err_vy": "|vy - cmd| (m/s)",
    "err_wz": "|wz - cmd| (rad/s)", "fall_rate": "share of episodes that fell", "left_right_ratio": "L/R samples",
    "lr": "learning rate", "noise_std": "policy noise std", "kl": "KL", "command_scale": "command curriculum scale",
    "level_slopes": "mean slopes level (1 = 15 deg)", "level_steps": "mean steps level (1 = 5 cm)",
}
LOG_SCALE = {"lr"}
MARKER_GID = "marker"  # gid of the vertical marker lines, to tell them from the curves


@dataclass
class RunCurves:
    """A run's epoch records on one axis, and where to draw its markers."""

    name: str
    records: list[dict[str, Any]]
    resumes: list[int] = field(default_factory=list)  # epochs at which the run resumed
    curriculum_start: int | None = None
    transitions: list[tuple[int, str]] = field(default_factory=list)  # (epoch, new terrain)


def resolve_metric(name: str) -> str:
    return ALIASES.get(name, name)


def _resume_epochs(folder: Path, offset: int) -> list[int]:
    try:
        return [offset + int(m.data["epoch"]) for m in read_run_log(folder, topics=["/event"])
                if m.data.get("kind") == "resume"]
    except McapLogError:
        return []  # no log (yet), or one cut before its first message


def load_curves(run_dir: Path) -> RunCurves:
    """Train records, then the curriculum stage's (epochs continued), with their markers."""
    run_dir = Path(run_dir)
    metrics = run_dir / "metrics.jsonl"
    train = MetricsLog.read(metrics) if metrics.exists() else []
    curves = RunCurves(run_dir.name, list(train), resumes=_resume_epochs(run_dir, 0))
    stage = run_dir / "curriculum" / "metrics.jsonl"
    if stage.exists():
        offset = (train[-1]["epoch"] + 1) if train else 0
        curves.curriculum_start = offset
        for record in MetricsLog.read(stage):
            curves.records.append({**record, "epoch": offset + record["epoch"]})
        curves.resumes += _resume_epochs(run_dir / "curriculum", offset)
    curves.transitions = [(r["epoch"], r["curriculum_transition"]) for r in curves.records if r.get("curriculum_transition")]
    return curves


def plot_runs(runs: list[RunCurves], metrics: list[str], out: Path) -> plt.Figure:
    """Draw the panels, save them to `out` (PNG/SVG/PDF by suffix) and return the figure."""
    metrics = [resolve_metric(m) for m in metrics]
    cols = 2 if len(metrics) > 1 else 1
    rows = (len(metrics) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6.4 * cols, 3.0 * rows), squeeze=False, sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, metric in enumerate(metrics):
        ax = axes[i // cols][i % cols]
        for j, run in enumerate(runs):
            colour = colours[j % len(colours)]
            points = [(r["epoch"], r[metric]) for r in run.records if isinstance(r.get(metric), (int, float))]
            if points:
                xs, ys = zip(*points)
                ax.plot(xs, ys, color=colour, label=run.name, linewidth=1.2)
            for epoch in run.resumes:
                ax.axvline(epoch, color=colour, linestyle=":", linewidth=0.8, gid=MARKER_GID)
            if run.curriculum_start is not None:
                ax.axvline(run.curriculum_start, color=colour, linestyle="--", linewidth=0.8, gid=MARKER_GID)
            for epoch, _ in run.transitions:
                ax.axvline(epoch, color=colour, linestyle="-.", linewidth=0.8, gid=MARKER_GID)
        ax.set_title(TITLES.get(metric, metric), fontsize=10)
        if metric in LOG_SCALE and ax.lines:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    for k in range(len(metrics), rows * cols):
        axes[k // cols][k % cols].set_visible(False)
    for k in range(max(0, len(metrics) - cols), len(metrics)):  # the lowest visible panel of each column
        axes[k // cols][k % cols].set_xlabel("epoch")
        axes[k // cols][k % cols].tick_params(labelbottom=True)
    handles, labels = axes[0][0].get_legend_handles_labels()
    legend_note = "dotted: resume, dashed: curriculum stage starts, dash-dot: terrain transition"
    fig.legend(handles, labels, loc="upper center", ncol=min(len(labels), 4) or 1, fontsize=9, frameon=False)
    fig.text(0.5, 0.005, legend_note, ha="center", fontsize=8, color="0.4")
    fig.tight_layout(rect=(0, 0.02, 1, 0.97 - 0.02 * ((len(labels) - 1) // 4)))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    return fig


def curve_lines(ax) -> list:
    """The curves of a panel (without the vertical markers)."""
    return [line for line in ax.get_lines() if line.get_gid() != MARKER_GID]

"""Shared helpers of the evaluation suite's PNG figures, one file per experiment (`<experiment>.png`).

Each experiment's plot function (`Experiment.plot`, next to the experiment in
`evaluation.experiments`) reads its result's `series` and draws the paper's figure for it
with these helpers. Figures are built with matplotlib's object API
(`matplotlib.figure.Figure`, Agg canvas), so no display and no global pyplot state are involved.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

DPI = 110
PANEL = (4.6, 3.4)  # inches per panel


def new_figure(panels: int) -> tuple[Figure, list]:
    fig = Figure(figsize=(PANEL[0] * panels, PANEL[1]), dpi=DPI, layout="constrained")
    axes = fig.subplots(1, panels, squeeze=False)[0]
    for ax in axes:
        ax.grid(alpha=0.3)
    return fig, list(axes)


def save_figure(fig: Figure, out_dir: Path, name: str) -> Path:
    path = Path(out_dir) / f"{name}.png"
    fig.savefig(path)
    return path


def note_if_empty(ax, values: np.ndarray, note: str) -> None:
    """Say so on the panel when there is nothing to draw (e.g. no robot completed a turn)."""
    if not np.isfinite(values).any():
        ax.text(0.5, 0.5, note, transform=ax.transAxes, ha="center", va="center", color="grey")


def draw_identity(ax, values: np.ndarray) -> None:
    top = float(np.nanmax(np.abs(values))) if np.isfinite(values).any() else 1.0
    ax.plot([0, top], [0, top], color="grey", lw=1, ls="--", label="ideal")

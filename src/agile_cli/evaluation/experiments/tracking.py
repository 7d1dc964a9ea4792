"""Tracking over the training command ranges: omnidirectional tracking (random commands in every
direction) and the command grid (the worst command of a 5 x 5 x 5 grid over those ranges, from
rest and from walking).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.control.batched import Controller
from agile_cli.evaluation.experiments.protocol import (
    SETTLE_S, WALK_START_MPS, constant_command_trace, switch_command_trace,
)
from agile_cli.evaluation.experiments.result import (
    Target,
    Experiment, ExperimentResult, finite_mean, fraction_true, wilson_interval,
)
from agile_cli.evaluation.plots import new_figure, note_if_empty, save_figure
from agile_cli.evaluation.signals import tracking_errors


OMNI_DURATION_S = 8.0  # s per command
OMNI_ACCELERATE_S = 1.0  # excluded from the tracking error: the robot is still reaching the command


def omnidirectional_tracking(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs: int = 64,
                             duration_s: float = OMNI_DURATION_S, accelerate_s: float = OMNI_ACCELERATE_S,
                             settle_s: float = SETTLE_S) -> ExperimentResult:
    """Commands drawn uniformly from the full training ranges (vx, vy, wz), held for
    `duration_s`: the velocity tracking the policy was trained for, everywhere at once."""
    c = env_cfg.commands
    rng = seeded_rng(seed, "omni_commands")
    lo, hi = np.array([c.vx[0], c.vy[0], c.wz[0]]), np.array([c.vx[1], c.vy[1], c.wz[1]])
    command = rng.uniform(lo, hi, size=(envs, 3))
    trace, settle = constant_command_trace(controller, env_cfg, seed, command, duration_s=duration_s, settle_s=settle_s)
    measured = slice(settle + int(round(accelerate_s / trace.dt)), trace.steps)
    xy_error, wz_error = tracking_errors(trace.lin_vel[measured], trace.ang_vel[measured], trace.alive[measured], command)
    speed = np.linalg.norm(command[:, :2], axis=1)
    bands = ((0.0, 1.0), (1.0, 2.0), (2.0, np.inf))
    groups = []
    for a, b in bands:
        g = (speed >= a) & (speed < b)
        groups.append({"command_speed_mps": f"{a:g}-{b:g}" if np.isfinite(b) else f">= {a:g}", "robots": int(g.sum()),
                       "xy_error_mps": finite_mean(xy_error[g]), "wz_error_radps": finite_mean(wz_error[g]),
                       "fallen": fraction_true(~trace.survived[g])})
    return OMNIDIRECTIONAL.result(
        paper=OMNIDIRECTIONAL.paper.format(c=c),
        definitions=(f"{envs} robots, each with one command drawn uniformly from the training ranges, held for "
                     f"{duration_s:g} s; the first {accelerate_s:g} s are excluded. xy error: mean |v_xy - c_xy| of the "
                     "body-frame velocity over the measured samples, a fallen robot's samples after its fall counting "
                     "as standing still (error |c_xy|: a robot that falls early does not drop out of the error), "
                     "averaged over robots; wz error likewise. Fall rate: share of robots that fell."),
        summary={"xy_error_mps": finite_mean(xy_error), "wz_error_radps": finite_mean(wz_error),
                 "fall_rate": fraction_true(~trace.survived)},
        groups=groups,
        series={"command": command, "xy_error_mps": xy_error, "wz_error_radps": wz_error},
        episodes=[trace.episode(int(np.argmax(speed)), "omnidirectional/fastest_command")],
    )


def plot_omnidirectional(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    command = s["command"]
    fig, (a, b) = new_figure(2)
    a.scatter(np.linalg.norm(command[:, :2], axis=1), s["xy_error_mps"], s=12)
    a.set(xlabel="|c_xy| commanded (m/s)", ylabel="mean |v_xy - c_xy| (m/s)", title="linear velocity error")
    note_if_empty(a, s["xy_error_mps"], "no samples")
    b.scatter(np.abs(command[:, 2]), s["wz_error_radps"], s=12, color="C1")
    b.set(xlabel="|c_wz| commanded (rad/s)", ylabel="mean |w_z - c_wz| (rad/s)", title="yaw rate error")
    return save_figure(fig, out_dir, r.name)


OMNIDIRECTIONAL = Experiment(
    name="omnidirectional", title="Omnidirectional velocity tracking over the training command ranges",
    # a template: the run fills in the training command ranges (c = env_cfg.commands)
    paper=("Training commands are drawn uniformly from vx, vy in [{c.vx[0]:g}, {c.vx[1]:g}] m/s and wz in "
           "[{c.wz[0]:g}, {c.wz[1]:g}] rad/s; the controller tracks them (the paper reports the linear and angular "
           "speed experiments of Fig. 1; this experiment checks all directions at once)."),
    easier="Not an experiment of the paper: a check of the training objective, on the nominal model.",
    run=omnidirectional_tracking, plot=plot_omnidirectional,
    targets=(Target("omnidirectional", "xy_error_mps", high=0.25), Target("omnidirectional", "fall_rate", high=0.05)),
)


# ============================================================================ command grid (the worst command)
GRID_POINTS = 5  # per command axis: 5 x 5 x 5 cells over the training ranges (vx x vy x wz)
GRID_ROBOTS_PER_CELL = 8  # per cell and start: 8 x 125 x 2 = 2,000 robots in one batch
GRID_STARTS = ("rest", "walking")  # walking: at WALK_START_MPS forward for walk_s before the switch
GRID_WALK_S = 1.0
GRID_HOLD_S = 4.0  # s at the cell's command
GRID_ACCELERATE_S = 1.0  # after the switch, excluded from the tracking error
GRID_FALL_TARGET = Target("command_grid", "grid_worst_fall_rate", high=0.05, set="skills")  # no cell with more falls
# m/s; no cell with a larger mean |v_xy - c_xy| (proposed: 2x the omnidirectional mean)
GRID_ERROR_TARGET = Target("command_grid", "grid_worst_tracking_error_mps", high=0.5, set="skills")
# rad/s; no cell with a larger mean |w_z - c_wz|: the yaw half of the command is gated too (a robot that
# ignores yaw errs by |c_wz|, up to 3.14 in the grid's outer cells); the xy bound's number, in rad/s (issue 31)
GRID_WZ_ERROR_TARGET = Target("command_grid", "grid_worst_wz_error_radps", high=0.5, set="skills")


def _cell_name(start: str, command: np.ndarray) -> str:
    vx, vy, wz = (float(x) for x in command)
    return f"{start}: vx {vx:+.3g}, vy {vy:+.3g}, wz {wz:+.3g}"


def command_grid(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *,
                 envs_per_cell: int = GRID_ROBOTS_PER_CELL, points: int = GRID_POINTS,
                 starts: Sequence[str] = GRID_STARTS, walk_speed: float = WALK_START_MPS, walk_s: float = GRID_WALK_S,
                 hold_s: float = GRID_HOLD_S, accelerate_s: float = GRID_ACCELERATE_S,
                 settle_s: float = SETTLE_S) -> ExperimentResult:
    """Every command of a `points`^3 grid over the training ranges, from rest and from walking
    (`walk_speed` forward, then the switch): the fall rate and tracking error of each cell,
    and the worst cell. All robots in one batch."""
    starts = tuple(starts)
    if unknown := [s for s in starts if s not in GRID_STARTS]:
        raise ValueError(f"unknown grid start(s) {unknown}; choose from {GRID_STARTS}")
    if points < 1 or envs_per_cell < 1:
        raise ValueError(f"points and envs_per_cell must be at least 1, got {points}, {envs_per_cell}")
    c = env_cfg.commands
    axes = [np.linspace(lo, hi, points) for lo, hi in (c.vx, c.vy, c.wz)]
    cells = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)  # (C, 3), wz fastest
    num_cells, num_starts = len(cells), len(starts)
    command = np.tile(np.repeat(cells, envs_per_cell, axis=0), (num_starts, 1))  # robot order: start, cell, robot
    walking = np.repeat(np.array([s == "walking" for s in starts]), num_cells * envs_per_cell)
    before = np.zeros_like(command)
    before[walking, 0] = walk_speed
    trace, switch = switch_command_trace(controller, env_cfg, seed, before, command, before_s=walk_s,
                                          duration_s=hold_s, settle_s=settle_s)
    measured = slice(switch + int(round(accelerate_s / trace.dt)), trace.steps)
    xy_error, wz_error = tracking_errors(trace.lin_vel[measured], trace.ang_vel[measured], trace.alive[measured],
                                         command)  # (N,) each
    fell = ~trace.survived  # falls from the first step on: a walking start that falls before the switch counts

    shape = (num_starts, num_cells, envs_per_cell)
    falls = fell.reshape(shape).sum(axis=2)
    fall_rate = falls / envs_per_cell  # (S, C)
    cell_xy = xy_error.reshape(shape).mean(axis=2)
    cell_wz = wz_error.reshape(shape).mean(axis=2)
    groups = []
    for s, start in enumerate(starts):
        for k, cell in enumerate(cells):
            groups.append({"start": start, "vx_mps": float(cell[0]), "vy_mps": float(cell[1]), "wz_radps": float(cell[2]),
                           "fall_rate": float(fall_rate[s, k]),
                           "fall_rate_upper95": wilson_interval(int(falls[s, k]), envs_per_cell)[1],
                           "xy_error_mps": float(cell_xy[s, k]), "wz_error_radps": float(cell_wz[s, k])})
    # the worst cell: the most falls, then the largest tracking error
    order = np.lexsort((-cell_xy.ravel(), -fall_rate.ravel()))
    worst = np.unravel_index(order[0], fall_rate.shape)
    worst_tracking = np.unravel_index(int(np.argmax(cell_xy)), cell_xy.shape)
    pooled_falls, robots = int(fell.sum()), int(fell.size)
    summary = {
        "grid_worst_fall_rate": float(fall_rate[worst]),
        "grid_worst_cell": _cell_name(starts[worst[0]], cells[worst[1]]),
        "grid_worst_tracking_error_mps": float(cell_xy[worst_tracking]),
        "grid_worst_tracking_cell": _cell_name(starts[worst_tracking[0]], cells[worst_tracking[1]]),
        "grid_worst_wz_error_radps": float(cell_wz.max()),
        "grid_cells_over_5pct_falls": int((fall_rate > GRID_FALL_TARGET.high).sum()), "grid_cells": int(fall_rate.size),
        "grid_fall_rate": pooled_falls / robots, "grid_fall_rate_upper95": wilson_interval(pooled_falls, robots)[1],
        "grid_tracking_error_mean_mps": float(cell_xy.mean()),
        **{f"grid_worst_fall_rate_{start}": float(fall_rate[s].max()) for s, start in enumerate(starts)},
        "grid_robots_per_cell": envs_per_cell,
        "grid_targets_met": bool(fall_rate.max() <= GRID_FALL_TARGET.high and cell_xy.max() <= GRID_ERROR_TARGET.high
                                 and cell_wz.max() <= GRID_WZ_ERROR_TARGET.high),
    }
    zero_of_n = wilson_interval(0, envs_per_cell)[1]
    detect = lambda p: 1 - (1 - p) ** envs_per_cell  # noqa: E731  (chance that a cell at fall rate p shows a fall)
    worst_robot = int(np.ravel_multi_index((worst[0], worst[1], 0), shape))
    return COMMAND_GRID.result(
        paper=COMMAND_GRID.paper.format(c=c),
        definitions=(f"{points} x {points} x {points} commands, evenly spaced over the training ranges (vx, vy "
                     f"{', '.join(f'{x:+.3g}' for x in axes[0])} m/s / {', '.join(f'{x:+.3g}' for x in axes[1])} m/s, "
                     f"wz {', '.join(f'{x:+.3g}' for x in axes[2])} rad/s), {envs_per_cell} robots per command and "
                     f"start ({robots} robots). Starts: {' and '.join(starts)}; all settle {settle_s:g} s at zero "
                     f"command, then for {walk_s:g} s the walking robots get {walk_speed:g} m/s forward while the "
                     f"others stand, then every robot gets its cell's command for {hold_s:g} s. Fall rate: share of a "
                     "cell's robots that fell at any time (a walking start that falls before the switch counts). "
                     f"Tracking error: mean |v_xy - c_xy| (body frame) over the last {hold_s - accelerate_s:g} s, a "
                     "fallen robot's samples after its fall counting as standing still (error |c_xy|), averaged over "
                     "the cell's robots; wz error likewise. The worst cell has the most falls, then the largest error. "
                     f"Targets: no cell above {GRID_FALL_TARGET.high:.0%} falls, no cell above {GRID_ERROR_TARGET.high:g} m/s "
                     f"and no cell above {GRID_WZ_ERROR_TARGET.high:g} rad/s (grid_targets_met). Resolution: with {envs_per_cell} robots a cell reads in steps of "
                     f"1/{envs_per_cell}, so above {GRID_FALL_TARGET.high:.0%} means any fall in the cell; a cell that truly "
                     f"falls 5% / 10% / 25% of the time shows a fall with probability {detect(0.05):.0%} / "
                     f"{detect(0.1):.0%} / {detect(0.25):.0%}, no fall in {envs_per_cell} bounds a cell below "
                     f"{zero_of_n:.0%} (Wilson 95%, fall_rate_upper95), and the pooled rate over {robots} robots "
                     f"resolves {wilson_interval(0, robots)[1]:.2%} (grid_fall_rate_upper95 with no fall)."),
        summary=summary,
        groups=groups,
        series={"axes_vx": axes[0], "axes_vy": axes[1], "axes_wz": axes[2], "starts": np.array(starts),
                "fall_rate": fall_rate.reshape(num_starts, points, points, points),
                "xy_error_mps": cell_xy.reshape(num_starts, points, points, points)},
        episodes=[trace.episode(worst_robot, "command_grid/worst_cell")],
    )


def plot_command_grid(r: ExperimentResult, out_dir: Path) -> Path:
    """Per start, the worst over wz of each (vx, vy): the fall rate, then the tracking error."""
    s = r.series
    starts = list(s["starts"])
    fig, axes = new_figure(2 * len(starts))
    vx, vy = s["axes_vx"], s["axes_vy"]
    panels = [(s["fall_rate"], "fall rate", GRID_FALL_TARGET.high, 1.0), (s["xy_error_mps"], "|v_xy - c_xy| (m/s)",
                                                                      GRID_ERROR_TARGET.high, None)]
    k = 0
    for values, label, target, top in panels:
        for i, start in enumerate(starts):
            ax = axes[k]
            k += 1
            worst = values[i].max(axis=2)  # (vx, vy)
            vmax = top or max(float(worst.max()), 1e-6)
            image = ax.imshow(worst.T, origin="lower", cmap="magma_r", vmin=0.0, vmax=vmax, aspect="auto")
            for a in range(len(vx)):
                for b in range(len(vy)):  # over the target: marked with *
                    ax.text(a, b, f"{worst[a, b]:.2g}{'*' if worst[a, b] > target else ''}", ha="center",
                            va="center", fontsize=7, color="white" if worst[a, b] > 0.5 * vmax else "black")
            ax.set_xticks(range(len(vx)), [f"{x:+.3g}" for x in vx])
            ax.set_yticks(range(len(vy)), [f"{y:+.3g}" for y in vy])
            fig.colorbar(image, ax=ax, shrink=0.8)
            ax.grid(False)
            ax.set(xlabel="vx command (m/s)", ylabel="vy command (m/s)", title=f"{label}, from {start} (worst over wz)")
    return save_figure(fig, out_dir, r.name)


COMMAND_GRID = Experiment(
    name="command_grid", title="The worst command: a grid over the training command ranges, from rest and walking",
    # a template: the run fills in the training command ranges (c = env_cfg.commands)
    paper=("Not an experiment of the paper, which trains on commands drawn uniformly from vx, vy in [{c.vx[0]:g}, "
           "{c.vx[1]:g}] m/s and wz in [{c.wz[0]:g}, {c.wz[1]:g}] rad/s and shows selected commands (Fig. 1); "
           "here every corner and edge of those ranges is tried, and the worst command is reported, not the average."),
    easier=("The nominal model on flat ground, with at most one command switch per robot; the robots per cell "
            "resolve a cell's fall rate coarsely (see the definitions), the pooled rate finely."),
    run=command_grid, plot=plot_command_grid, targets=(GRID_FALL_TARGET, GRID_ERROR_TARGET, GRID_WZ_ERROR_TARGET),
)

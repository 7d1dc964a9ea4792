"""Sweeps: train every (group, seed) of an experiment as its own `agile train` process.

What: a sweep file names a preset, the seeds, overrides shared by every run, and groups
that differ in a few overrides (e.g. domain randomization off / on for Fig. 6):

    [sweep]
    name = "fig6"                 # runs go to <runs root>/fig6/<group>-s<seed>
    preset = "small"
    seeds = [0, 1, 2, 3, 4]
    set = ["env.commands.grow_ranges=false", "epochs=80"]    # every run
    # config = "flat.toml"        # optional TOML applied on top of the preset,
    #                             # relative to the sweep file

    [[sweep.groups]]
    name = "no-dr"
    set = ["env.randomization.enabled=false"]

    [[sweep.groups]]
    name = "dr"
    set = ["env.randomization.enabled=true"]

Each run is `agile train --preset P --seed S --set ... --run-dir DIR --quiet` (group
overrides after the shared ones, so a group wins), with its output in `DIR.log`.

Why processes: a run is a long, memory-hungry job that owns its threads; a separate
process per run isolates crashes and makes a killed sweep restartable. Rerunning a sweep
does only what is left: a finished run is skipped, an interrupted (or killed) run is
continued with `agile train --resume DIR` from its last checkpoint, and a directory
that holds a run with another configuration is reported as a conflict, never touched.
Stopping: locally, Ctrl-C reaches every training through the terminal; a SIGTERM sent
to the sweep alone is passed on to the trainings it runs; each stops after its epoch's
checkpoint. On Ray, the driver cancels its tasks (`ray_backend`), with the same result.

Where: locally, `parallel` processes at a time (default: usable CPUs // threads per
run, the larger of the config's `torch_threads` and `env.threads`); or, given a Ray
address, the same `run_one` function as Ray tasks that each reserve that many CPUs
(`pipeline/ray_backend.run_sweep_on_ray`; Ray is optional: `pip install agile-cli[ray]`; run
directories must then be on a file system every node mounts at the same path).
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from agile_cli.errors import AgileError
from agile_cli.pipeline import child
from agile_cli.interrupts import signals_handled, stop_signal
from agile_cli.rl.config import ConfigError, format_validation_error, read_toml, resolve_config
from agile_cli.tracking.manifest import RunFileError, RunManifest, config_hash

# Group and sweep names become directory names.
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"

Action = Literal["start", "restart", "resume", "skip", "conflict"]


class SweepError(AgileError):
    """The sweep file is invalid or the sweep cannot run; the message says why."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SweepGroup(_Strict):
    name: str = Field(pattern=NAME_PATTERN)
    set: list[str] = []


class SweepSpec(_Strict):
    name: str = Field(pattern=NAME_PATTERN)
    preset: str = "small"
    config: Path | None = None
    seeds: list[int] = Field(min_length=1)
    set: list[str] = []
    groups: list[SweepGroup] = Field(min_length=1)

    @field_validator("seeds")
    @classmethod
    def _unique_seeds(cls, seeds: list[int]) -> list[int]:
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds repeat: {seeds}")
        return seeds

    @field_validator("groups")
    @classmethod
    def _unique_groups(cls, groups: list[SweepGroup]) -> list[SweepGroup]:
        names = [g.name for g in groups]
        if len(set(names)) != len(names):
            raise ValueError(f"group names repeat: {names}")
        return groups


class SweepFile(_Strict):
    sweep: SweepSpec


def load_sweep(path: Path) -> SweepSpec:
    """Parse and validate a sweep file; a relative `config` is resolved against its folder."""
    path = Path(path)
    data = read_toml(path, "sweep file", SweepError)
    try:
        spec = SweepFile.model_validate(data).sweep
    except ValidationError as e:
        raise SweepError(format_validation_error(e, str(path))) from None
    if spec.config is not None and not spec.config.is_absolute():
        spec = spec.model_copy(update={"config": (path.parent / spec.config).resolve()})
    return spec


@dataclass(frozen=True)
class PlannedRun:
    """One (group, seed) of a sweep: where it goes and how to start it."""

    group: str
    seed: int
    run_dir: Path
    train_args: tuple[str, ...]  # what follows `agile train` for a fresh start
    config_hash: str  # of the resolved config, as the run's manifest records it
    threads: int
    epochs: int = 0  # the config's, for the progress display

    @property
    def log_path(self) -> Path:
        return self.run_dir.with_name(self.run_dir.name + ".log")


def plan_sweep(spec: SweepSpec, runs_root: Path, groups: Sequence[str] | None = None) -> list[PlannedRun]:
    """Every (group, seed) with its resolved config, seed by seed and within a seed the groups
    in file order (a sweep cut short then has the same seeds in every group, which the
    report's group comparisons need); only the named `groups` if given (SweepError for a
    name the file lacks).

    Resolving here checks every override before any training starts; a bad one is a
    SweepError naming the group.
    """
    from agile_cli.run.run import resolved_dict  # same serialization as the manifest's

    names = [g.name for g in spec.groups]
    unknown = [g for g in (groups or []) if g not in names]
    if unknown:
        raise SweepError(f"--groups: no group {', '.join(map(repr, unknown))} in sweep {spec.name!r}; groups: {', '.join(names)}")
    sweep_dir = (Path(runs_root) / spec.name).absolute()
    planned = []
    for seed in spec.seeds:
        for group in spec.groups:
            if groups and group.name not in groups:
                continue
            overrides = [*spec.set, *group.set]
            try:
                cfg = resolve_config(spec.preset, spec.config, overrides, seed=seed)
            except ConfigError as e:
                raise SweepError(f"group {group.name!r}, seed {seed}: {e}") from None
            run_dir = sweep_dir / f"{group.name}-s{seed}"
            args = ["--preset", spec.preset, "--seed", str(seed)]
            if spec.config is not None:
                args += ["--config", str(spec.config)]
            for text in overrides:
                args += ["--set", text]
            args += ["--run-dir", str(run_dir), "--quiet"]
            planned.append(PlannedRun(group.name, seed, run_dir, tuple(args), config_hash(resolved_dict(cfg)),
                                      max(cfg.torch_threads, cfg.env.threads), cfg.epochs))
    return planned


def next_action(run: PlannedRun) -> tuple[Action, str]:
    """What running `run` now means, and why, judged from its directory:
    start (nothing there), skip (finished), resume (stopped after a checkpoint), restart
    (stopped before its first checkpoint: nothing to resume from) or conflict (the
    directory holds a run with another config, an unreadable manifest, or checkpoints
    that are all damaged)."""
    from agile_cli.rl.checkpoint import CheckpointError, latest_checkpoint

    manifest_path = run.run_dir / "manifest.json"
    if run.run_dir.exists() and not run.run_dir.is_dir():
        return "conflict", f"{run.run_dir} is a file, not a run folder; move it away"
    if not manifest_path.exists():
        return "start", "new run"
    try:
        manifest = RunManifest.load(manifest_path)
    except RunFileError as e:
        return "conflict", str(e)
    if manifest.config_hash != run.config_hash:
        return "conflict", (f"{run.run_dir} holds a run with another config (hash {manifest.config_hash}, "
                            f"the sweep's is {run.config_hash}); remove it or rename the sweep")
    if manifest.status == "finished":
        return "skip", "already finished"
    try:
        latest = latest_checkpoint(run.run_dir / "checkpoints")
    except CheckpointError as e:  # starting over would delete its logged epochs
        return "conflict", f"{e}; its logs stay: move the run away to train it again"
    if latest is None:
        return "restart", f"{manifest.status} before its first checkpoint; starting over"
    return "resume", f"{manifest.status}; continuing from its last checkpoint"


def train_command(run: PlannedRun, action: Action) -> list[str]:
    """The `agile train` command line for `action` (`child.agile_command`)."""
    if action == "resume":
        return child.agile_command("train", "--resume", str(run.run_dir), "--quiet")
    if action == "restart":
        return child.agile_command("train", *run.train_args, "--force")
    return child.agile_command("train", *run.train_args)


@dataclass(frozen=True)
class RunEvent:
    """News of a run for the progress display: it started a training (`epochs` None) or
    has logged `epochs` epochs; `node` says where it runs (Ray: the node's address)."""

    run_dir: Path
    action: str
    epochs: int | None = None
    total_epochs: int = 0
    node: str = ""


@dataclass(frozen=True)
class RunOutcome:
    run: PlannedRun
    action: Action
    detail: str
    status: str  # the manifest's status afterwards (finished, interrupted, failed), or "conflict"
    returncode: int | None
    seconds: float

    @property
    def ok(self) -> bool:
        return self.status == "finished"


# The local trainings now running, so that a SIGTERM sent to the sweep alone (`kill`, a
# scheduler) reaches them too: a terminal's Ctrl-C reaches the whole process group by itself.
_running: set[subprocess.Popen] = set()
_running_lock = threading.Lock()
_stopping = threading.Event()


def stop_running_trainings(signum: int | None) -> None:
    """Start no further run and, if `signum`, send it to every training now running (each
    stops after its epoch's checkpoint and is resumed by the next `agile sweep`). A second
    stop signal meanwhile does nothing (the stop is under way), so it cannot cut the loop
    short. (Masking the signal would not do: Python runs its handlers in the main thread
    whichever thread the kernel picked.)"""
    with signals_handled(lambda signum, frame: None), _running_lock:
        _stopping.set()
        for proc in _running:
            if signum is not None and proc.poll() is None:
                proc.send_signal(signum)


def run_one(run: PlannedRun, on_event: Callable[[RunEvent], None] = lambda event: None, *,
            own_session: bool = False) -> RunOutcome:
    """Bring one run to completion (see `next_action`); output appended to `run.log_path`,
    its start and epochs told to `on_event`; `own_session`: see `child.start`."""
    started = time.perf_counter()
    action, detail = next_action(run)
    if action == "skip":
        return RunOutcome(run, action, detail, "finished", None, 0.0)
    if action == "conflict":
        return RunOutcome(run, action, detail, "conflict", None, 0.0)
    if _stopping.is_set():
        return RunOutcome(run, action, "not started: the sweep was stopped", "interrupted", None, 0.0)
    command = train_command(run, action)
    run.run_dir.parent.mkdir(parents=True, exist_ok=True)
    with open(run.log_path, "a") as log:
        stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
        log.write(f"# {stamp} {action}: {' '.join(command)}\n")
        log.flush()
        proc = child.start(command, log, own_session=own_session)
        with _running_lock:
            _running.add(proc)
            if _stopping.is_set():  # stopped while this one was starting
                proc.send_signal(signal.SIGTERM)
        try:
            on_event(RunEvent(run.run_dir, action, total_epochs=run.epochs))
            returncode = child.wait(proc, run.run_dir / "metrics.jsonl",
                                    lambda n: on_event(RunEvent(run.run_dir, action, n, run.epochs)))
        finally:
            with _running_lock:
                _running.discard(proc)
    try:
        status = RunManifest.load(run.run_dir / "manifest.json").status
    except RunFileError:
        status = "failed"  # it died before writing a manifest
    if returncode != 0 and status == "running":
        status = "failed"  # it crashed without recording how it ended
    return RunOutcome(run, action, detail, status, returncode, time.perf_counter() - started)


def usable_cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def default_parallel(runs: list[PlannedRun]) -> int:
    """Runs at a time so that their threads fill, but do not oversubscribe, the CPUs."""
    threads = max((r.threads for r in runs), default=1)
    return max(1, usable_cpus() // threads)


def run_sweep(
    runs: list[PlannedRun],
    *,
    parallel: int,
    on_done: Callable[[RunOutcome], None] = lambda outcome: None,
    on_event: Callable[[RunEvent], None] = lambda event: None,
) -> list[RunOutcome]:
    """Run every planned run, `parallel` at a time here (on Ray: `ray_backend.run_sweep_on_ray`);
    `on_event` hears of each start and epoch, `on_done` is called as each run ends (both
    from worker threads). Returns the outcomes in completion order."""
    outcomes = []
    _stopping.clear()
    pool = ThreadPoolExecutor(max_workers=parallel)
    try:
        for future in as_completed([pool.submit(run_one, run, on_event) for run in runs]):
            outcome = future.result()
            on_done(outcome)
            outcomes.append(outcome)
    except KeyboardInterrupt:
        # Ctrl-C: the terminal has sent SIGINT to the trainings too. SIGTERM came to the
        # sweep alone: pass it on. Either way they stop after a checkpoint; no new run starts.
        stop_running_trainings(signal.SIGTERM if stop_signal() == signal.SIGTERM else None)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)  # wait for the running ones to end
    return outcomes


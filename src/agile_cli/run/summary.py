"""One run as read from disk: its folder, manifest (config, seed, status), epoch records
and stage statuses; `load_run` reads it, for the run listing and comparison
(`agile runs ...`) as for the symmetry report.

Light to import (no numpy, torch or MCAP reader at module level): `agile runs list`
imports it and must start fast.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agile_cli.run.layout import INCOMPLETE_FILE, MANIFEST_FILE, RunError
from agile_cli.run.stages import MARKER_NAME, STAGES as STAGE_NAMES, outputs_intact
from agile_cli.tracking.epochs import METRICS_FILE, EpochCounts, read_epoch_log
from agile_cli.tracking.manifest import MetricsLog, RunFileError, RunManifest

FINAL_METRICS = ("mean_reward", "err_vx", "err_vy", "err_wz", "fall_rate", "left_right_ratio")


@dataclass
class RunSummary:
    """One run folder as read from disk (see `load_run`)."""

    path: Path
    manifest: RunManifest | None
    error: str | None = None  # why the manifest (or, in a listing, metrics.jsonl) could not be read
    records: list[dict[str, Any]] = field(default_factory=list)  # metrics.jsonl as written, every key
    epochs: list[EpochCounts] = field(default_factory=list)  # both epoch logs merged; not read for a listing

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def config(self) -> dict[str, Any]:
        return self.manifest.config if self.manifest else {}

    @property
    def seed(self) -> int | None:
        return self.manifest.seed if self.manifest else None

    @property
    def status(self) -> str:
        return "unreadable" if self.error or not self.manifest else self.manifest.status

    @property
    def preset(self) -> str | None:
        return self.manifest.config.get("preset") if self.manifest else None

    @property
    def epochs_planned(self) -> int | None:
        return self.manifest.config.get("epochs") if self.manifest else None

    @property
    def num_envs(self) -> int:
        return int(self.config["env"]["num_envs"])

    @property
    def samples_per_epoch(self) -> int:
        return self.num_envs * int(self.config["steps_per_env"])

    @property
    def samples(self) -> int:
        return sum(int(r.get("samples", 0)) for r in self.records)

    @property
    def wall_time_s(self) -> float:
        """Seconds spent in epochs (collection + update), summed over every start and resume."""
        return sum(float(r.get("time_collect", 0.0)) + float(r.get("time_update", 0.0)) for r in self.records)

    @property
    def last(self) -> dict[str, Any]:
        return self.records[-1] if self.records else {}

    def stage_statuses(self) -> dict[str, str]:
        """complete / incomplete / missing per pipeline stage, from the stage folders (a
        stage whose marker is damaged or lists an output that is gone is incomplete)."""
        out = {}
        for stage in STAGE_NAMES:
            folder = self.path / stage
            if (folder / MARKER_NAME).exists():
                complete = outputs_intact(self.path, stage) and not (
                    stage == "export" and _exported_before_training_ended(folder))
                out[stage] = "complete" if complete else "incomplete"
            elif (folder / INCOMPLETE_FILE).exists():
                out[stage] = "incomplete"
            else:
                out[stage] = "missing"
        return out

    def as_dict(self) -> dict[str, Any]:
        return {
            "run": str(self.path), "name": self.name, "status": self.status, "preset": self.preset,
            "seed": self.seed,
            "epochs": len(self.records), "epochs_planned": self.epochs_planned,
            "samples": self.samples, "wall_time_s": round(self.wall_time_s, 3),
            "final": {k: self.last.get(k) for k in FINAL_METRICS},
            "stages": self.stage_statuses(), "error": self.error,
        }


def _exported_before_training_ended(export_dir: Path) -> bool:
    """`agile export-controller --allow-incomplete` exported a checkpoint of an unfinished training."""
    try:
        return json.loads((export_dir / "controller.json").read_text()).get("train_complete") is False
    except (OSError, ValueError):
        return False


def load_run(path: Path, *, listing: bool = False) -> RunSummary:
    """A run folder's manifest, metrics.jsonl and merged epoch records (`read_epoch_log`).

    A run that cannot be analysed is a RunError naming it and why: no folder, no or an
    unreadable manifest, no epoch log, a damaged log. With `listing` (what `agile runs`
    shows) only the manifest and metrics.jsonl are read, so that listing many runs never
    opens their rollout logs, and an unreadable manifest or metrics log is kept as
    `error`: the listing still shows the run.
    """
    path = Path(path)
    if listing:
        try:
            manifest = RunManifest.load(path / MANIFEST_FILE)
        except RunFileError as e:
            return RunSummary(path, None, error=str(e))
        metrics = path / METRICS_FILE
        try:
            records = MetricsLog.read(metrics) if metrics.exists() else []
        except RunFileError as e:  # one damaged log does not hide the other runs of a listing
            return RunSummary(path, manifest, error=str(e))
        return RunSummary(path, manifest, records=records)
    if not path.is_dir():
        raise RunError(f"{path}: no such run directory")
    if not (path / MANIFEST_FILE).exists():
        raise RunError(f"{path}: not a run directory (no manifest.json)")
    try:
        manifest = RunManifest.load(path / MANIFEST_FILE)
        log = read_epoch_log(path)
    except RunFileError as e:  # EpochLogError included
        raise RunError(str(e)) from None
    return RunSummary(path, manifest, records=log.metrics, epochs=log.epochs)

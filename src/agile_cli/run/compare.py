"""Many runs side by side: find them, summarize each, and tell which config keys differ.

What `agile runs list` and `agile runs compare` print. A run is a folder with a
`manifest.json`; runs in progress and killed runs are read as far as they got.
"""

from __future__ import annotations

import fnmatch
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agile_cli.run.layout import INCOMPLETE_FILE
from agile_cli.run.stages import MARKER_NAME
from agile_cli.run.stages import STAGES as STAGE_NAMES
from agile_cli.tracking.manifest import MetricsLog, RunFileError, RunManifest

FINAL_METRICS = ("mean_reward", "err_vx", "err_vy", "err_wz", "fall_rate", "left_right_ratio")


@dataclass
class RunSummary:
    """One run as the listing and the comparison show it."""

    path: Path
    manifest: RunManifest | None
    error: str | None = None  # why the manifest could not be read
    records: list[dict[str, Any]] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def status(self) -> str:
        return self.manifest.status if self.manifest else "unreadable"

    @property
    def preset(self) -> str | None:
        return self.manifest.config.get("preset") if self.manifest else None

    @property
    def epochs_planned(self) -> int | None:
        return self.manifest.config.get("epochs") if self.manifest else None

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
        """complete / incomplete / missing per pipeline stage, from the stage folders."""
        out = {}
        for stage in STAGE_NAMES:
            folder = self.path / stage
            if (folder / MARKER_NAME).exists():
                out[stage] = "incomplete" if stage == "export" and _exported_before_training_ended(folder) else "complete"
            elif (folder / INCOMPLETE_FILE).exists():
                out[stage] = "incomplete"
            else:
                out[stage] = "missing"
        return out

    def as_dict(self) -> dict[str, Any]:
        return {
            "run": str(self.path), "name": self.name, "status": self.status, "preset": self.preset,
            "seed": self.manifest.seed if self.manifest else None,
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


def load_run(path: Path) -> RunSummary:
    """A run folder's manifest and metrics; an unreadable manifest is kept as `error`."""
    path = Path(path)
    try:
        manifest = RunManifest.load(path / "manifest.json")
    except RunFileError as e:
        return RunSummary(path, None, error=str(e))
    metrics = path / "metrics.jsonl"
    records = MetricsLog.read(metrics) if metrics.exists() else []
    return RunSummary(path, manifest, records=records)


def discover_runs(root: Path) -> list[Path]:
    """Every run folder under `root` (any depth: sweeps nest their runs), sorted."""
    return sorted(p.parent for p in Path(root).glob("**/manifest.json"))


def filter_runs(runs: list[RunSummary], *, status: str | None = None, preset: str | None = None,
                glob: str | None = None) -> list[RunSummary]:
    """Runs whose status and preset equal the given ones and whose name or path matches `glob`."""
    out = []
    for run in runs:
        if status is not None and run.status != status:
            continue
        if preset is not None and run.preset != preset:
            continue
        if glob is not None and not (fnmatch.fnmatch(run.name, glob) or fnmatch.fnmatch(str(run.path), glob)):
            continue
        out.append(run)
    return out


def flatten(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{'ppo': {'clip': 0.2}} -> {'ppo.clip': 0.2} (lists and tuples stay values)."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


_MISSING = object()


def config_differences(configs: list[dict[str, Any]], missing: Any = None,
                       ignore: Callable[[str], bool] = lambda key: False) -> dict[str, list[Any]]:
    """The dotted config keys (not `ignore`d) whose values are not the same in every
    config, with each config's value (`missing` where a config lacks the key), in key order."""
    flat = [flatten(c) for c in configs]
    keys = sorted(k for k in set().union(*flat) if not ignore(k)) if flat else []
    diff = {}
    for key in keys:
        values = [f.get(key, _MISSING) for f in flat]
        if any(v != values[0] for v in values[1:]):
            diff[key] = [missing if v is _MISSING else v for v in values]
    return diff


def compare_runs(runs: list[RunSummary]) -> dict[str, Any]:
    """What `agile runs compare` shows: differing config keys, final metrics, stage statuses."""
    readable = [r for r in runs if r.manifest is not None]
    return {
        "runs": [r.as_dict() for r in runs],
        "config_differences": config_differences([r.manifest.config for r in readable]) if len(readable) > 1 else {},
        "config_runs": [r.name for r in readable],
    }

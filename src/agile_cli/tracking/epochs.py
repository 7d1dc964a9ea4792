"""A run's per-epoch records, read from its two epoch logs in one place.

A training run logs every epoch twice: a line of `metrics.jsonl` and an `/epoch`
message of the MCAP rollout log. `read_epoch_log` merges them into one record per epoch:

* the `/epoch` messages of every segment of the rollout log, including one cut short by
  a kill (read as far as its last complete chunk), are the primary source;
* `metrics.jsonl` fills in epochs the rollout log lacks (an epoch's metrics line is on
  disk before its MCAP chunk, so a killed run can have one more epoch there) and is the
  only source of a run without a rollout log;
* a resumed run starts a new segment with an `/event` `{"kind": "resume", "epoch": k}`:
  epochs >= k logged before it belong to the abandoned continuation and are dropped, and
  for any epoch logged twice the later message wins.

The MCAP reader (and numpy with it) is imported only when a log is read, so that the
run listing, which imports this module, starts fast.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agile_cli.tracking.manifest import MetricsLog, RunFileError
from agile_cli.tracking.schemas import EPOCH_TOPIC, EVENT_TOPIC

METRICS_FILE = "metrics.jsonl"


class EpochLogError(RunFileError):
    """A run has no epoch log, or its rollout log cannot be read; the message names the run."""


@dataclass(frozen=True)
class EpochCounts:
    """What one epoch of one run contributes: samples and falls by side, and the reward."""

    epoch: int
    samples_left: int
    samples_right: int
    samples_none: int
    falls_left: int
    falls_right: int
    mean_reward: float | None
    source: str  # "mcap" or "metrics"

    @property
    def ratio(self) -> float | None:
        return self.samples_left / self.samples_right if self.samples_right else None


@dataclass(frozen=True)
class EpochLog:
    """A run's epochs, one record each in ascending order, and `metrics.jsonl` as written."""

    epochs: list[EpochCounts]
    metrics: list[dict[str, Any]]  # every line of metrics.jsonl with all its keys; [] without the file


def _counts(record: dict[str, Any], source: str) -> EpochCounts:
    return EpochCounts(
        epoch=int(record["epoch"]),
        samples_left=int(record["samples_left"]), samples_right=int(record["samples_right"]),
        samples_none=int(record["samples_none"]),
        falls_left=int(record["falls_left"]), falls_right=int(record["falls_right"]),
        mean_reward=record.get("mean_reward"), source=source,
    )


def read_epoch_log(run_dir: Path) -> EpochLog:
    """The merged per-epoch records of `run_dir` (see the module docstring).

    EpochLogError when the run has neither log or its rollout log is unreadable;
    RunFileError when `metrics.jsonl` is corrupt (a torn last line is not corruption).
    """
    from agile_cli.tracking.mcap_log import McapLogError, read_run_log, segment_paths

    run_dir = Path(run_dir)
    has_mcap = bool(segment_paths(run_dir))
    metrics_path = run_dir / METRICS_FILE
    if not has_mcap and not metrics_path.exists():
        raise EpochLogError(f"{run_dir}: neither a rollout log (rollouts.mcap) nor metrics.jsonl: nothing to report")
    epochs: dict[int, EpochCounts] = {}
    if has_mcap:
        try:
            for message in read_run_log(run_dir, topics=[EPOCH_TOPIC, EVENT_TOPIC]):
                if message.topic == EVENT_TOPIC:
                    if message.data.get("kind") == "resume":
                        resumed_at = int(message.data["epoch"])
                        epochs = {e: c for e, c in epochs.items() if e < resumed_at}
                    continue
                counts = _counts(message.data, "mcap")
                epochs[counts.epoch] = counts
        except McapLogError as e:
            raise EpochLogError(f"{run_dir}: unreadable rollout log: {e}") from None
    metrics = MetricsLog.read(metrics_path) if metrics_path.exists() else []
    for record in metrics:
        epochs.setdefault(int(record["epoch"]), _counts(record, "metrics"))
    return EpochLog(epochs=[epochs[e] for e in sorted(epochs)], metrics=metrics)

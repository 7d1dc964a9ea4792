"""Checkpointed pipeline stages: skip work that is already done, redo work that is stale.

A run goes through the stages train -> curriculum -> impact-test -> mirror -> evaluate
-> export. Each stage writes into its own folder ``<run_dir>/<stage>/`` and, once it has
finished, a marker ``<run_dir>/<stage>/COMPLETE.json``::

    {"stage": "evaluate", "inputs_hash": "...", "config_hash": "...",
     "finished_at": "2024-05-01T12:00:00+00:00", "outputs": ["evaluate/report.md", ...]}

``inputs_hash`` covers everything the stage's result depends on (its config section and
the files it reads, e.g. the policy it evaluates). Rerunning a command therefore skips a
stage whose marker carries the same hash, and redoes it when an input changed or when
``--force`` is given. The marker is written last, atomically, and removed before a stage
is redone, so a crashed or failed stage never looks complete.

This module is the marker side of a stage only: `run_checkpointed` (skip, clear, work,
mark) is what every stage's work goes through, and `pipeline.registry.run_stage` is the
one way to run a stage (lock, prerequisites, then the stage's work).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel

from agile_cli.choices import STAGES
from agile_cli.errors import AgileError
from agile_cli.tracking.manifest import canonical_json, utc_now_iso, write_json_atomic

MARKER_NAME = "COMPLETE.json"

StageStatus = Literal["missing", "complete", "stale"]
Status = Literal["complete", "skipped", "incomplete", "interrupted"]


class StageError(AgileError):
    """A stage's prerequisite is not met or its marker is unusable."""


class StageMarker(BaseModel):
    """Contents of ``<run_dir>/<stage>/COMPLETE.json``."""

    stage: str
    inputs_hash: str
    config_hash: str
    finished_at: str
    # Relative to the run directory, in POSIX form.
    outputs: list[str]


@dataclass(frozen=True)
class StageOutcome:
    """What running a stage did, the same shape for every stage: its status and what the
    stage reports (JSON-able); `detail["marker"]` is the stage marker where there is one."""

    stage: str
    status: Status
    detail: dict[str, Any]

    @property
    def skipped(self) -> bool:
        return self.status == "skipped"

    @property
    def marker(self) -> dict[str, Any] | None:
        return self.detail.get("marker")


def _check_stage(stage: str) -> None:
    if stage not in STAGES:
        raise ValueError(f"unknown stage {stage!r}; stages are {', '.join(STAGES)}")


def stage_dir(run_dir: Path, stage: str) -> Path:
    """The folder a stage writes into."""
    _check_stage(stage)
    return Path(run_dir) / stage


def marker_path(run_dir: Path, stage: str) -> Path:
    """Where a stage's ``COMPLETE.json`` lives."""
    return stage_dir(run_dir, stage) / MARKER_NAME


def _content_digest(path: Path) -> bytes:
    """sha256 of a file's content, or of a folder's files (relative name and content)."""
    digest = hashlib.sha256()
    if path.is_dir():
        for file in sorted(p for p in path.rglob("*") if p.is_file()):
            digest.update(file.relative_to(path).as_posix().encode() + b"\0")
            digest.update(hashlib.sha256(file.read_bytes()).digest())
    else:
        digest.update(path.read_bytes())
    return digest.digest()


def inputs_hash(*parts: Any) -> str:
    """Hash of a stage's inputs, in order: JSON-able values (config pieces) by their
    canonical JSON, ``Path`` objects by the content of the file (or of every file below
    the folder) they name. A missing path raises ``FileNotFoundError``."""
    digest = hashlib.sha256()
    for part in parts:
        # Each part is tagged and reduced to a fixed-size digest first, so that
        # neighbouring parts cannot run into each other.
        if isinstance(part, Path):
            if not part.exists():
                raise FileNotFoundError(f"{part}: stage input not found")
            digest.update(b"path\0" + _content_digest(part))
        else:
            digest.update(b"json\0" + hashlib.sha256(canonical_json(part)).digest())
    return digest.hexdigest()[:16]


def _read_marker(run_dir: Path, stage: str) -> StageMarker | None:
    """The stage's marker, None if there is none; ``StageError`` if it is damaged."""
    path = marker_path(run_dir, stage)
    try:
        return StageMarker.model_validate(json.loads(path.read_text(encoding="utf-8")))
    except FileNotFoundError:
        return None
    except (ValueError, OSError) as exc:  # bad JSON, bad UTF-8, pydantic's ValidationError
        raise StageError(f"{path}: stage marker is damaged ({exc}); rerun `agile {stage}`") from exc


def _missing_outputs(run_dir: Path, marker: StageMarker) -> list[str]:
    return [output for output in marker.outputs if not (Path(run_dir) / output).exists()]


def outputs_intact(run_dir: Path, stage: str) -> bool:
    """True if the stage's marker loads and every output it lists still exists: what a
    listing of runs can check without recomputing each stage's inputs hash."""
    try:
        marker = _read_marker(run_dir, stage)
    except StageError:
        return False
    return marker is not None and not _missing_outputs(run_dir, marker)


def _status_and_marker(
    run_dir: Path, stage: str, inputs_hash: str
) -> tuple[StageStatus, StageMarker | None]:
    try:
        marker = _read_marker(run_dir, stage)
    except StageError:
        return "stale", None
    if marker is None:
        return "missing", None
    if marker.inputs_hash != inputs_hash or _missing_outputs(run_dir, marker):
        return "stale", marker
    return "complete", marker


def stage_status(run_dir: Path, stage: str, inputs_hash: str) -> StageStatus:
    """``"complete"`` if the stage finished with these inputs and its outputs still exist,
    ``"stale"`` if it finished with other inputs (or its marker or outputs are damaged),
    ``"missing"`` if it never finished."""
    return _status_and_marker(run_dir, stage, inputs_hash)[0]


def mark_complete(
    run_dir: Path,
    stage: str,
    inputs_hash: str,
    config_hash: str,
    outputs: Sequence[Path | str],
) -> dict[str, Any]:
    """Atomically write the stage's marker and return its contents.

    ``outputs`` are paths inside ``run_dir``, as a stage builds them from its folder
    (``stage_dir / "report.json"``); they are stored relative to ``run_dir``. Each must
    exist, since a marker listing files that were never written would be a lie.
    """
    run_dir = Path(run_dir)
    path = marker_path(run_dir, stage)
    relative = []
    for output in map(Path, outputs):
        if not output.exists():
            raise StageError(f"{stage} stage reported output {output}, which does not exist")
        try:
            relative.append(output.resolve().relative_to(run_dir.resolve()).as_posix())
        except ValueError:
            raise StageError(
                f"{stage} stage output {output} is outside the run directory {run_dir}"
            ) from None
    marker = StageMarker(
        stage=stage,
        inputs_hash=inputs_hash,
        config_hash=config_hash,
        finished_at=utc_now_iso(),
        outputs=relative,
    ).model_dump()
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, marker)
    return marker


def clear_stage(run_dir: Path, stage: str) -> None:
    """Remove the stage's marker (its outputs stay) so that the stage runs again."""
    marker_path(run_dir, stage).unlink(missing_ok=True)


def run_checkpointed(
    run_dir: Path,
    stage: str,
    inputs_hash: str,
    config_hash: str,
    fn: Callable[[Path], Sequence[Path | str]],
    *,
    force: bool = False,
    log: Callable[[str], None] = print,
) -> StageOutcome:
    """Run ``fn(stage_dir)`` unless the stage is already complete for ``inputs_hash``.

    ``fn`` returns the paths it wrote; they go into the marker. If ``fn`` raises, the
    exception propagates and the stage has no marker.
    """
    status, marker = _status_and_marker(run_dir, stage, inputs_hash)
    if status == "complete" and marker is not None and not force:
        log(
            f"{stage}: already complete for these inputs ({marker_path(run_dir, stage)}); "
            "skipping, use --force to redo it"
        )
        return StageOutcome(stage, "skipped", {"marker": marker.model_dump()})

    reason = {
        "missing": "not done yet",
        "stale": "inputs changed or earlier result damaged",
        "complete": "forced",
    }[status]
    log(f"{stage}: running ({reason})")
    # Drop the old marker first: from here on the stage's folder may be half rewritten.
    clear_stage(run_dir, stage)
    directory = stage_dir(run_dir, stage)
    directory.mkdir(parents=True, exist_ok=True)
    outputs = fn(directory)
    marker = mark_complete(run_dir, stage, inputs_hash, config_hash, outputs)
    return StageOutcome(stage, "complete", {"marker": marker})


def require_complete(run_dir: Path, stage: str) -> dict[str, Any]:
    """The marker of a stage a later stage depends on; ``StageError`` saying what to run
    if that stage has not finished or its outputs are gone."""
    run_dir = Path(run_dir)
    marker = _read_marker(run_dir, stage)
    if marker is None:
        raise StageError(
            f"run {run_dir.name} has not finished its {stage} stage "
            f"(no {marker_path(run_dir, stage)}): run `agile {stage}` first"
        )
    missing = _missing_outputs(run_dir, marker)
    if missing:
        raise StageError(
            f"run {run_dir.name}: outputs of its {stage} stage are missing ({', '.join(missing)}): "
            f"rerun `agile {stage} --force`"
        )
    return marker.model_dump()

"""Crash-safe training checkpoints: save, load, find the latest, prune; RNG capture.

A checkpoint directory holds ``iter_000100.pt``, ``iter_000200.pt``, ... and a one-line
text file ``latest`` naming the newest checkpoint known to be complete.

What a killed or crashed run can rely on:

* A checkpoint file is complete or absent: it is written to a temporary file, fsynced
  and renamed into place (``atomic_write_bytes``).
* ``latest`` is rewritten only after the checkpoint it names is durable, so it never
  names a partial file. If ``latest`` is lost or names a damaged file anyway (disk
  trouble, a hand edit), ``find_resume_checkpoint`` falls back to the newest loadable
  file and says which files it passed over (the trainer reports them).
* ``prune_checkpoints`` keeps the ``keep_last`` newest files, so an older intact
  checkpoint is there to fall back to.
* Files load with ``torch.load(weights_only=True)``: a checkpoint holds only tensors,
  numbers, strings, lists and dicts, and loading one cannot execute code. Saving checks
  this by loading the serialized bytes back, so a payload that could not be resumed from
  fails at save time, not hours later at resume time.
* Damage is detected: the CRC32 of every member of the checkpoint's zip archive is
  checked before unpickling, because torch itself would load a file whose tensor data
  was overwritten without complaint.

RNG state (torch CPU, numpy global, python ``random``) goes into the payload through
``rng_state_dict`` / ``restore_rng_state``, converted to weights_only-safe types.
"""

from __future__ import annotations

import io
import random
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agile_cli.errors import AgileError
from agile_cli.tracking.manifest import atomic_write_bytes

LATEST_POINTER = "latest"
_CHECKPOINT_NAME = re.compile(r"^iter_(\d+)\.pt$")


class CheckpointError(AgileError):
    """A checkpoint is missing, damaged or unsavable; the message names the file."""


def checkpoint_path(ckpt_dir: Path, iteration: int) -> Path:
    """Where the checkpoint of ``iteration`` lives: ``<ckpt_dir>/iter_{iteration:06d}.pt``."""
    return Path(ckpt_dir) / f"iter_{iteration:06d}.pt"


def save_checkpoint(path: Path, payload: dict[str, Any], *, update_latest: bool = True) -> None:
    """Write ``payload`` to ``path`` atomically, then (for training checkpoints) point
    ``latest`` at it; a stage output such as ``train/policy.pt`` passes update_latest=False.

    The payload is serialized in memory and loaded back with ``weights_only=True`` first:
    one that could not be resumed from raises ``CheckpointError`` and nothing is written.
    """
    path = Path(path)
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    try:
        torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
    except Exception as exc:  # the weights-only unpickler names the offending type
        raise CheckpointError(
            f"{path}: payload would not load with weights_only=True; store only tensors, "
            f"numbers, strings, lists and dicts ({exc})"
        ) from exc
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)
    if update_latest:
        atomic_write_bytes(path.parent / LATEST_POINTER, f"{path.name}\n".encode())


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load a checkpoint on CPU, raising ``CheckpointError`` naming the file if it is
    missing, truncated or corrupt."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        with zipfile.ZipFile(path) as archive:
            damaged_member = archive.testzip()
    except Exception as exc:  # BadZipFile for a truncated file, OSError, EOFError, ...
        raise CheckpointError(
            f"{path}: checkpoint is truncated or not a torch checkpoint ({exc})"
        ) from exc
    if damaged_member is not None:
        raise CheckpointError(
            f"{path}: checkpoint is corrupt (checksum mismatch in {damaged_member})"
        )
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as exc:  # torch raises RuntimeError, EOFError, KeyError, UnpicklingError, ...
        raise CheckpointError(
            f"{path}: checkpoint cannot be loaded ({type(exc).__name__}: {exc})"
        ) from exc
    if not isinstance(payload, dict):
        raise CheckpointError(
            f"{path}: checkpoint holds a {type(payload).__name__}, expected a dict"
        )
    return payload


def _is_loadable(path: Path) -> bool:
    try:
        load_checkpoint(path)
    except CheckpointError:
        return False
    return True


def _iteration_files(ckpt_dir: Path) -> list[Path]:
    """The ``iter_*.pt`` files of ``ckpt_dir``, oldest iteration first."""
    if not ckpt_dir.is_dir():
        return []
    numbered = []
    for path in ckpt_dir.iterdir():
        match = _CHECKPOINT_NAME.match(path.name)
        if match:
            numbered.append((int(match.group(1)), path))
    return [path for _, path in sorted(numbered)]


def _latest_pointer_target(ckpt_dir: Path) -> Path | None:
    """The file ``latest`` names, or None if it is missing or does not hold a file name."""
    try:
        name = (ckpt_dir / LATEST_POINTER).read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError):
        return None
    # Only a bare file name in this directory is valid; anything else is damage.
    if not name or Path(name).name != name:
        return None
    return ckpt_dir / name


@dataclass
class ResumePoint:
    """The checkpoint a run resumes from, and the newer ones passed over as damaged."""

    path: Path
    damaged: list[tuple[Path, str]] = field(default_factory=list)  # (file, why it does not load)


def find_resume_checkpoint(ckpt_dir: Path) -> ResumePoint | None:
    """The newest intact checkpoint of ``ckpt_dir``: the file ``latest`` names, else the
    highest-numbered ``iter_*.pt`` that loads. None if the folder holds no checkpoint at
    all; ``CheckpointError`` naming every damaged file if none of them loads.
    Candidates are fully loaded to check them, so the cost is one checkpoint read each."""
    ckpt_dir = Path(ckpt_dir)
    target = _latest_pointer_target(ckpt_dir)
    candidates = ([target] if target is not None and target.exists() else [])
    candidates += [path for path in reversed(_iteration_files(ckpt_dir)) if path != target]
    damaged: list[tuple[Path, str]] = []
    for candidate in candidates:
        try:
            load_checkpoint(candidate)
        except CheckpointError as exc:
            damaged.append((candidate, str(exc)))
            continue
        return ResumePoint(candidate, damaged)
    if damaged:
        raise CheckpointError(f"{ckpt_dir}: no intact checkpoint to resume from; damaged: "
                              + "; ".join(why for _, why in damaged))
    return None


def latest_checkpoint(ckpt_dir: Path) -> Path | None:
    """The path of the newest intact checkpoint (see ``find_resume_checkpoint``), or None
    if ``ckpt_dir`` has no checkpoint at all. A folder whose every checkpoint is damaged
    raises ``CheckpointError``: a run that had checkpoints is not one that never got to
    its first (which a sweep restarts from scratch)."""
    point = find_resume_checkpoint(ckpt_dir)
    return None if point is None else point.path


def prune_checkpoints(ckpt_dir: Path, keep_last: int) -> list[Path]:
    """Delete all but the ``keep_last`` newest ``iter_*.pt`` files, never deleting the one
    ``latest`` names. Returns the deleted paths."""
    if keep_last < 0:
        raise ValueError(f"keep_last must be >= 0, got {keep_last}")
    ckpt_dir = Path(ckpt_dir)
    files = _iteration_files(ckpt_dir)
    keep = set(files[max(len(files) - keep_last, 0):]) if keep_last else set()
    target = _latest_pointer_target(ckpt_dir)
    if target is not None:
        keep.add(target)
    deleted = [path for path in files if path not in keep]
    for path in deleted:
        path.unlink()
    return deleted


def rng_state_dict() -> dict[str, Any]:
    """The state of every global RNG a training run draws from, as weights_only-safe values."""
    bit_generator, key, pos, has_gauss, cached_gaussian = np.random.get_state(legacy=True)
    version, mt_state, gauss_next = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {
            "bit_generator": bit_generator,
            # A uint32 numpy array is not weights_only-safe; int64 holds it exactly.
            "key": torch.from_numpy(key.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached_gaussian),
        },
        "python": {"version": version, "state": list(mt_state), "gauss_next": gauss_next},
    }


def restore_rng_state(state: dict[str, Any]) -> None:
    """Put every global RNG back into the state ``rng_state_dict`` captured."""
    torch.set_rng_state(state["torch"])
    numpy_state = state["numpy"]
    np.random.set_state(
        (
            numpy_state["bit_generator"],
            numpy_state["key"].numpy().astype(np.uint32),
            numpy_state["pos"],
            numpy_state["has_gauss"],
            numpy_state["cached_gaussian"],
        )
    )
    python_state = state["python"]
    random.setstate(
        (python_state["version"], tuple(python_state["state"]), python_state["gauss_next"])
    )

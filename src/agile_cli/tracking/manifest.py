"""What a run directory records about itself: the manifest and the metrics log.

Every training run writes two small files next to its checkpoints:

* ``manifest.json`` (``RunManifest``): the command line, the fully resolved config and
  its hash, the seed, the code identity (git commit, or a hash of the package source),
  library versions, host and thread settings, start/end time and status. It answers
  "how exactly was this produced?" and lets ``agile train --resume`` refuse to continue a
  run with different code or config.
* ``metrics.jsonl`` (``MetricsLog``): one JSON object per line, appended and fsynced per
  epoch so that it survives a SIGKILL. A kill can tear at most the last line; readers
  ignore it, and on resume ``MetricsLog.truncate_after`` drops the lines written after
  the checkpoint being resumed from.

Files that are rewritten (the manifest, the truncated metrics log) go through
``atomic_write_bytes``: a crash leaves either the old or the new file, never a mix.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import platform
import secrets
import socket
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any, BinaryIO, Literal

from pydantic import BaseModel, Field, ValidationError

from agile_cli.choices import RUN_STATUSES
from agile_cli.errors import AgileError

# src/agile_cli: the code whose identity code_version() reports.
PACKAGE_DIR = Path(__file__).resolve().parent.parent

# Distribution names reported by package_versions(), besides Python itself.
TRACKED_DISTRIBUTIONS = (
    "agile-cli",
    "torch",
    "torchrl",
    "tensordict",
    "mujoco",
    "numpy",
    "mcap",
    "pydantic",
    "typer",
    "rich",
)

RunStatus = Literal[RUN_STATUSES]


class RunFileError(AgileError):
    """A file of a run directory is missing or damaged; the message names the file."""


# ---------------------------------------------------------------------------
# Atomic writes
# ---------------------------------------------------------------------------


def _fsync_dir(directory: Path) -> None:
    """Make a rename or file creation inside ``directory`` durable."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as exc:
        # Some filesystems cannot fsync a directory; the rename has still happened.
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP):
            raise
    finally:
        os.close(fd)


@contextmanager
def atomic_output(path: Path) -> Iterator[BinaryIO]:
    """A binary file to write that replaces ``path`` when the block ends, so that a crash
    leaves the old or the new file, never half of one.

    The data goes to a temporary file in the same directory (a rename is only atomic
    within one filesystem), is flushed and fsynced, then renamed over ``path``; finally
    the directory is fsynced so the rename itself survives a power loss. An exception in
    the block removes the temporary file and leaves ``path`` as it was.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    # os.open with 0o666 lets the umask decide the final permissions, as a plain open()
    # would (tempfile.mkstemp would make every run file private to its owner).
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Replace ``path`` with ``data`` atomically (see ``atomic_output``)."""
    with atomic_output(path) as f:
        f.write(data)


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON to ``path`` atomically (see ``atomic_write_bytes``)."""
    text = json.dumps(obj, indent=2) + "\n"
    atomic_write_bytes(Path(path), text.encode("utf-8"))


# ---------------------------------------------------------------------------
# Reproducibility metadata
# ---------------------------------------------------------------------------


def _git(repo_dir: Path, *args: str) -> bytes | None:
    """stdout of ``git -C repo_dir args``, or None if git is missing or the command fails."""
    # Without optional locks `git status` does not rewrite the index, so it cannot make
    # a git command the user runs at the same moment fail on index.lock.
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0"}
    try:
        done = subprocess.run(
            ["git", "-C", str(repo_dir), *args],
            capture_output=True,
            env=env,
            timeout=30,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout if done.returncode == 0 else None


def git_info(repo_dir: Path | None = None) -> dict[str, Any]:
    """The commit checked out in ``repo_dir`` (default: the package's source) and whether
    tracked files differ from it.

    Both values are None when ``repo_dir`` is not in a git repository, the repository has
    no commit yet, or git is not installed. Untracked files do not count as dirty, so
    run outputs inside the work tree do not change the code identity.
    """
    repo_dir = PACKAGE_DIR if repo_dir is None else Path(repo_dir)
    head = _git(repo_dir, "rev-parse", "--verify", "HEAD")
    status = _git(repo_dir, "status", "--porcelain", "--untracked-files=no")
    if head is None or status is None:
        return {"commit": None, "dirty": None}
    return {"commit": head.decode().strip(), "dirty": bool(status.strip())}


def package_versions() -> dict[str, str]:
    """Versions of Python and of the libraries that shape a run's results."""
    versions = {"python": platform.python_version()}
    for name in TRACKED_DISTRIBUTIONS:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def host_info() -> dict[str, Any]:
    """The machine a run ran on; ``usable_cpus`` is what this process may use (affinity)."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "usable_cpus": usable,
    }


def cpu_model() -> str:
    """The processor's model name ("AMD EPYC 7B13", "Intel(R) Xeon(R) Platinum 8481C"): per-epoch
    seconds and bf16 support differ by CPU, so every timing names it. Linux reads
    /proc/cpuinfo; elsewhere platform.processor(), or the architecture."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def canonical_json(obj: Any) -> bytes:
    """One byte string per JSON value: sorted keys, no whitespace (for hashing)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":")).encode("utf-8")


def config_hash(resolved: dict[str, Any]) -> str:
    """Short, order-independent hash of a resolved (JSON-able) config."""
    return hashlib.sha256(canonical_json(resolved)).hexdigest()[:16]


def _package_source_hash() -> str:
    """Hash of every .py file of the package, with its relative path, in sorted order."""
    digest = hashlib.sha256()
    for source in sorted(PACKAGE_DIR.rglob("*.py")):
        digest.update(source.relative_to(PACKAGE_DIR).as_posix().encode() + b"\0")
        digest.update(hashlib.sha256(source.read_bytes()).digest())
    return digest.hexdigest()[:16]


def code_version() -> str:
    """A string that changes exactly when the package's code changes; resume compares it.

    ``agile-cli-<version>-src-<hash of the package's .py files>``: what runs, not the git
    state, so committing docs or editing a README does not block resuming a run, while
    any edit of the package does. The git commit and dirty flag are recorded beside it in
    the manifest.
    """
    version = package_versions()["agile-cli"].replace(" ", "-")
    return f"agile-cli-{version}-src-{_package_source_hash()}"


def utc_now_iso() -> str:
    """The current time as an ISO-8601 UTC string, e.g. ``2024-05-01T12:00:00+00:00``."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


# ---------------------------------------------------------------------------
# The manifest
# ---------------------------------------------------------------------------


class RunManifest(BaseModel):
    """Everything needed to tell how a run was produced (``runs/<id>/manifest.json``)."""

    run_id: str
    command_line: list[str]
    config: dict[str, Any]
    config_hash: str
    seed: int
    git: dict[str, Any]
    code_version: str
    versions: dict[str, str]
    host: dict[str, Any]
    # Thread counts in effect, e.g. {"torch_intra_op": 2, "mujoco": 1}.
    threads: dict[str, int]
    start_time: str
    end_time: str | None = None
    status: RunStatus = "running"
    # Per-stage summaries (e.g. the stage's COMPLETE.json marker), keyed by stage name.
    stages: dict[str, dict[str, Any]] = Field(default_factory=dict)
    # Things that happened to the run, e.g. {"kind": "checkpoint_fallback", "damaged": [...], "used": ...}.
    events: list[dict[str, Any]] = Field(default_factory=list)

    @classmethod
    def create(
        cls,
        run_id: str,
        command_line: list[str],
        config: dict[str, Any],
        seed: int,
        threads: dict[str, int],
    ) -> RunManifest:
        """A manifest for a run starting now, with code, versions and host filled in."""
        return cls(
            run_id=run_id,
            command_line=list(command_line),
            config=config,
            config_hash=config_hash(config),
            seed=seed,
            git=git_info(),
            code_version=code_version(),
            versions=package_versions(),
            host=host_info(),
            threads=threads,
            start_time=utc_now_iso(),
        )

    def finish(self, status: RunStatus) -> None:
        """Record how the run ended and when (call ``save`` afterwards)."""
        self.status = status
        self.end_time = utc_now_iso()

    def save(self, path: Path) -> None:
        """Write the manifest atomically."""
        write_json_atomic(Path(path), self.model_dump(mode="json"))

    @classmethod
    def load(cls, path: Path) -> RunManifest:
        """Read a manifest, raising ``RunFileError`` naming the file if it is unusable."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise RunFileError(f"{path}: run manifest not found") from None
        except (ValueError, OSError) as exc:  # JSONDecodeError and UnicodeDecodeError
            raise RunFileError(f"{path}: run manifest is not readable JSON ({exc})") from exc
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(part) for part in first["loc"]) or "(top level)"
            more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
            raise RunFileError(f"{path}: run manifest has unexpected content: {where}: {first['msg']}{more}") from exc


# ---------------------------------------------------------------------------
# The metrics log
# ---------------------------------------------------------------------------


class MetricsLog:
    """Append-only JSON-lines log of per-epoch metrics (``runs/<id>/metrics.jsonl``).

    Every record must carry an integer ``"epoch"``: that is what lets a resumed run drop
    the records written after its checkpoint. Each ``append`` opens, writes one line,
    fsyncs and closes, so nothing is lost on a kill except, at worst, a torn last line.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        if self.path.exists():
            self._drop_torn_tail()
        else:
            self.path.touch()
            _fsync_dir(self.path.parent)

    def _drop_torn_tail(self) -> None:
        """Cut an incomplete last line (from a kill mid-write) so that the next record is
        not glued onto it, which would turn a harmless torn tail into corruption."""
        with open(self.path, "r+b") as f:
            data = f.read()
            if data and not data.endswith(b"\n"):
                f.truncate(data.rfind(b"\n") + 1)
                f.flush()
                os.fsync(f.fileno())

    def append(self, record: dict[str, Any]) -> None:
        """Write ``record`` as one line and make it durable before returning."""
        epoch = record.get("epoch")
        if not isinstance(epoch, int) or isinstance(epoch, bool) or epoch < 0:
            raise ValueError(f"metrics record needs a whole 'epoch' >= 0, got {epoch!r}")
        line = json.dumps(record, separators=(",", ":")) + "\n"
        with open(self.path, "ab") as f:
            f.write(line.encode("utf-8"))
            f.flush()
            os.fsync(f.fileno())

    @staticmethod
    def read(path: Path) -> list[dict[str, Any]]:
        """All complete records of a metrics log, in order.

        A final line without its newline is a write torn by a kill and is ignored. A bad
        line anywhere else (not JSON, not an object, no whole "epoch" >= 0: every reader
        orders records by it) is real corruption: ``RunFileError`` names file and line.
        """
        path = Path(path)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise RunFileError(f"{path}: metrics log not found") from None
        # The element after the last newline is b"" or the torn fragment: skip it.
        complete_lines = data.split(b"\n")[:-1]
        records = []
        for line_no, line in enumerate(complete_lines, start=1):
            try:
                record = json.loads(line)
            except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError
                raise RunFileError(f"{path}:{line_no}: corrupt metrics record ({exc})") from exc
            if not isinstance(record, dict):
                raise RunFileError(f"{path}:{line_no}: metrics record is not a JSON object")
            epoch = record.get("epoch")
            if not isinstance(epoch, int) or isinstance(epoch, bool) or epoch < 0:
                raise RunFileError(f"{path}:{line_no}: metrics record without a whole epoch number "
                                   f"(\"epoch\": {json.dumps(epoch)})")
            records.append(record)
        return records

    @staticmethod
    def truncate_after(path: Path, epoch: int) -> int:
        """Atomically keep only the records with ``record["epoch"] <= epoch``.

        Used on resume from the checkpoint of ``epoch``: a killed run may have logged
        epochs it never checkpointed, and they are about to be trained again. Returns the
        number of records dropped.
        """
        path = Path(path)
        records = MetricsLog.read(path)
        kept = []
        for record in records:  # read() checked that every record has a whole epoch
            if record["epoch"] <= epoch:
                kept.append(record)
        text = "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in kept)
        atomic_write_bytes(path, text.encode("utf-8"))
        return len(records) - len(kept)

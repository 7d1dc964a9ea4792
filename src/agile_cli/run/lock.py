"""One writer per run directory.

Every command that writes into a run (train, curriculum, impact-test, mirror, evaluate,
export, pipeline, and the trainings of a sweep) holds the run's lock while it works:

    with run_lock(run_dir, "agile train --resume"):
        ...

The lock is an OS file lock on `RUN/.lock` (`filelock`), so it is released by the OS
when its holder dies, however it dies. Beside it, `RUN/.lock.json` says who holds it
(pid, host, command, since): a second writer is refused with one line naming the run
and the holder's pid, and a holder that died without releasing (SIGKILL, a power loss)
is named in a warning when the next writer takes the lock over. Readers (`runs list`,
`runs show`, `symmetry-report`, ...) never take the lock: every run file is written
atomically or appended line by line, so a reader sees the old or the new state.
The lock is reentrant within one process (the pipeline holds it across its stages).
"""

from __future__ import annotations

import json
import logging
import os
import socket
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

from filelock import FileLock, Timeout

from agile_cli.errors import AgileError
from agile_cli.run.layout import LOCK_FILE

HOLDER_FILE = LOCK_FILE + ".json"
log = logging.getLogger(__name__)  # unconfigured, warnings reach stderr as bare lines
_held: dict[Path, int] = {}  # run dirs this process holds, with their nesting depth


class RunLockedError(AgileError):
    """Another process is writing into the run."""


def read_holder(run_dir: Path) -> dict | None:
    """Who holds (or last held, if it died) the run's lock; None if nobody."""
    try:
        return json.loads((Path(run_dir) / HOLDER_FILE).read_text())
    except (OSError, ValueError):
        return None


def _describe(holder: dict | None) -> str:
    if not holder:
        return "another process"
    return f"pid {holder.get('pid')} on {holder.get('host')} ({holder.get('command')}, since {holder.get('since')})"


@contextmanager
def run_lock(run_dir: Path, command: str | None = None) -> Iterator[None]:
    """Hold `run_dir`'s writer lock (creating the folder if needed); `RunLockedError`
    at once if another process holds it."""
    run_dir = Path(run_dir)
    key = run_dir.resolve()
    if key in _held:  # this process already writes here
        _held[key] += 1
        try:
            yield
        finally:
            _held[key] -= 1
        return
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(run_dir / LOCK_FILE), timeout=0)
    try:
        lock.acquire()
    except Timeout:
        raise RunLockedError(f"run {run_dir} is in use: {_describe(read_holder(run_dir))} is writing into it; "
                             "wait for it to finish or stop it, then retry") from None
    try:
        previous = read_holder(run_dir)
        if previous is not None:  # we hold the OS lock, so whoever wrote this is gone
            log.warning(f"warning: run {run_dir}: {_describe(previous)} ended without releasing the run's lock "
                        "(killed?); taking it over")
        holder = {"pid": os.getpid(), "host": socket.gethostname(),
                  "command": command or " ".join(["agile", *sys.argv[1:]]),
                  "since": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        (run_dir / HOLDER_FILE).write_text(json.dumps(holder) + "\n")
        _held[key] = 1
        try:
            yield
        finally:
            del _held[key]
            (run_dir / HOLDER_FILE).unlink(missing_ok=True)
    finally:
        lock.release()

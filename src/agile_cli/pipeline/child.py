"""The `agile` processes that a sweep (or a multi-seed bench) starts, one per run, locally
or inside a Ray task: how they are started, waited for and stopped.

Why not a plain `Popen(...).wait()`:
- A child must not outlive whoever started it. A Ray worker can be killed (SIGKILL, the
  out-of-memory killer, a lost node): its training would run on unseen, holding its run's
  lock, and a rerun of the sweep could not resume it. On Linux the child asks the kernel for
  SIGTERM when its parent dies (PR_SET_PDEATHSIG), and a training stops at its epoch's
  checkpoint on SIGTERM, so the run is resumable as after any other stop.
- Ray cancels a running task (`ray.cancel`) by raising KeyboardInterrupt in the worker's
  main thread, which Python can only do between bytecodes: a blocking waitpid would hold it
  off until the training ended. The wait polls instead, and on KeyboardInterrupt passes
  SIGTERM to the child and waits for its checkpoint.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

POLL_S = 0.25  # how often a wait looks at the child and its epochs
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def agile_command(*args: str) -> list[str]:
    """`agile ARGS` through this Python, so that a Ray worker runs its own environment's agile."""
    return [sys.executable, "-m", "agile_cli.cli.entry", *args]


def _die_with_parent() -> Callable[[], None] | None:
    """A preexec_fn asking for SIGTERM when the parent dies; None where prctl is missing."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)  # loaded here: the child only calls it
    except OSError:
        return None
    parent = os.getpid()

    def preexec() -> None:
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # the parent died before the request took effect
            os.kill(os.getpid(), signal.SIGTERM)

    return preexec


def start(command: list[str], log, *, own_session: bool = False) -> subprocess.Popen:
    """Start `command` with its output appended to the open file `log`, line-buffered so
    that the log fills epoch by epoch. `own_session` (in a Ray task): out of the worker's
    process group, which Ray kills outright (killpg) when the worker dies; the SIGTERM asked
    for above then stops the training at a checkpoint instead. Locally the child stays in
    the terminal's process group, so that Ctrl-C reaches it."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env,
                            preexec_fn=_die_with_parent(), start_new_session=own_session)


class EpochCounter:
    """Epochs a run has logged so far: the lines of its metrics.jsonl (one per epoch),
    read incrementally so that polling stays cheap."""

    def __init__(self, metrics_file: Path):
        self.path = Path(metrics_file)
        self.offset = 0
        self.count = 0

    def update(self) -> int:
        try:
            size = self.path.stat().st_size
            if size < self.offset:  # rewritten (a resume cuts epochs past its checkpoint)
                self.offset = self.count = 0
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                chunk = f.read(size - self.offset)
        except OSError:
            return self.count
        complete = chunk[: chunk.rfind(b"\n") + 1]  # a line still being written counts later
        self.offset += len(complete)
        self.count += complete.count(b"\n")
        return self.count


def wait(proc: subprocess.Popen, metrics_file: Path | None = None,
         on_epoch: Callable[[int], None] = lambda epochs: None) -> int:
    """The child's exit code, calling `on_epoch(epochs logged)` whenever the count grows.
    KeyboardInterrupt meanwhile (Ray's cancel): SIGTERM to the child, wait for it to
    checkpoint and end, then the KeyboardInterrupt goes on."""
    epochs = EpochCounter(metrics_file) if metrics_file is not None else None
    seen = -1
    try:
        while True:
            try:
                return proc.wait(timeout=POLL_S)
            except subprocess.TimeoutExpired:
                pass
            if epochs is not None and epochs.update() != seen:
                seen = epochs.count
                on_epoch(seen)
    except KeyboardInterrupt:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        proc.wait()
        raise

"""The processes a sweep or a Ray task starts (`pipeline/child.py`): they die with their
parent, Ray's way of cancelling a task reaches them, and their epochs are counted."""

from __future__ import annotations

import _thread
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from agile_cli.pipeline import child

# a stand-in training: on SIGTERM it notes the signal in a file and exits as a training does;
# the note appears whole (written aside, then renamed), so a test that waits for the file
# never reads it half written
TRAINING = textwrap.dedent("""
    import os, signal, sys, time
    def stop(signum, frame):
        with open(sys.argv[1] + ".part", "w") as part:
            part.write(f"stopped by {signum}")
        os.replace(sys.argv[1] + ".part", sys.argv[1])
        sys.exit(143)
    signal.signal(signal.SIGTERM, stop)
    open(sys.argv[1] + ".ready", "w").close()
    time.sleep(60)
""")


def wait_for_file(path: Path, timeout: float = 30) -> None:
    deadline = time.time() + timeout
    while not path.exists():
        assert time.time() < deadline, f"no {path}"
        time.sleep(0.02)


def test_a_cancel_raised_in_the_waiting_thread_stops_the_child_with_sigterm(tmp_path):
    """Ray's `ray.cancel` raises KeyboardInterrupt in the task's main thread as
    `_thread.interrupt_main()` does: the wait must notice it, pass SIGTERM on and wait."""
    note = tmp_path / "note"
    with open(tmp_path / "log", "w") as log:
        proc = child.start([sys.executable, "-c", TRAINING, str(note)], log)
    wait_for_file(Path(str(note) + ".ready"))
    # as in a Ray task (ray_backend sets it): Python's SIGINT handler, even where this test run
    # started with SIGINT ignored (a shell's background job, CI), where interrupt_main does nothing
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        threading.Timer(0.2, _thread.interrupt_main).start()
        with pytest.raises(KeyboardInterrupt):
            child.wait(proc)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert proc.returncode == 143 and note.read_text() == f"stopped by {int(signal.SIGTERM)}"


def test_a_child_gets_sigterm_when_its_parent_is_killed(tmp_path):
    """A Ray worker SIGKILLed: its training must not run on unseen (PR_SET_PDEATHSIG)."""
    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux's")
    note = tmp_path / "note"
    parent = textwrap.dedent(f"""
        import sys, time
        from agile_cli.pipeline import child
        child.start([sys.executable, "-c", {TRAINING!r}, {str(note)!r}], open({str(tmp_path / 'log')!r}, "w"))
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", parent])
    wait_for_file(Path(str(note) + ".ready"))
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    wait_for_file(note, 10)
    assert note.read_text() == f"stopped by {int(signal.SIGTERM)}"


def test_epochs_are_the_complete_lines_of_metrics_jsonl(tmp_path):
    metrics = tmp_path / "metrics.jsonl"
    counter = child.EpochCounter(metrics)
    assert counter.update() == 0  # no file yet
    metrics.write_text('{"epoch": 0}\n{"epoch": 1}\n{"epo')
    assert counter.update() == 2  # a line still being written counts once complete
    with open(metrics, "a") as f:
        f.write('ch": 2}\n')
    assert counter.update() == 3
    metrics.write_text('{"epoch": 0}\n')  # rewritten shorter (a resume cuts epochs past its checkpoint)
    assert counter.update() == 1


def test_in_a_ray_task_the_child_leaves_the_workers_process_group(tmp_path):
    """Ray kills a dead worker's process group outright: a training there could not stop at
    its checkpoint. With `own_session` it is out of it, and still dies with its parent."""
    with open(tmp_path / "log", "w") as log:
        grouped = child.start(["sleep", "30"], log)
        alone = child.start(["sleep", "30"], log, own_session=True)
    try:
        assert os.getpgid(grouped.pid) == os.getpgrp() and os.getpgid(alone.pid) == alone.pid
    finally:
        for proc in (grouped, alone):
            proc.kill()
            proc.wait()

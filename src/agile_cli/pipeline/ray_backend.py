"""Ray as the executor of many trainings: a sweep's runs (`agile sweep --ray-address`) and a
multi-seed bench's pipelines (`agile bench pipeline --seed ... --ray-address`), one Ray
task each. Only Ray's own APIs: `ray.remote` tasks that reserve the CPUs of their threads
(`num_cpus`; tasks beyond the cluster's CPUs queue in Ray), `ray.wait`, `ray.cancel`, node
affinity for the shared-folder check and a small actor that gathers the tasks' progress.

Where results live: run directories are written in place, on a file system that every
node mounts at the same path (NFS, ...; docs/cluster.md). So a rerun resumes a killed run
from its checkpoints wherever it lands, and `symmetry-report` reads the runs where they
are. Before the first task, every node with CPUs checks that it sees a file the driver
has just written in the output folder, and can write there: a node that cannot is one
`error:` line naming it and the path, and nothing starts.

Faults:
- a worker that dies (SIGKILL, out of memory, a lost node): its run is reported failed,
  naming the node and saying to rerun; the other runs go on. Its training got SIGTERM from
  the kernel (`child`; out of the worker's process group, which Ray kills outright) and
  stopped at a checkpoint, so the rerun resumes it. Tasks are not
  retried by Ray (`max_retries=0`): a run killed for memory would be killed again, and the
  person should hear of it.
- Ctrl-C or SIGTERM on the driver: every task is cancelled; a queued one never starts, a
  running one passes SIGTERM to its training, which checkpoints; the driver waits for them,
  then exits 130 / 143 like a local sweep.
"""

from __future__ import annotations

import logging
import queue
import secrets
import signal
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from agile_cli.interrupts import STOP_SIGNALS, signals_handled
from agile_cli.pipeline.sweep import PlannedRun, RunEvent, RunOutcome, SweepError, run_one

POLL_S = 0.25  # the driver's look at finished tasks and progress news
CHECK_TIMEOUT_S = 120.0  # a node's answer to the folder check: a new worker takes seconds
_TASK_OPTIONS = {"max_retries": 0}  # see the module's docstring


def _head(address: str) -> tuple[str, int] | None:
    host, _, port = address.rpartition(":")
    return (host, int(port)) if host and port.isdigit() else None  # None: 'auto', Ray finds it


def _check_reachable(address: str) -> None:
    """SweepError at once if nothing listens at host:port: ray.init would retry for minutes."""
    if (head := _head(address)) is None:
        return
    try:
        socket.create_connection(head, timeout=10).close()
    except OSError as e:
        raise SweepError(f"--ray-address {address}: no Ray head answers there ({e.strerror or e}); start one with "
                         f"`ray start --head` (docs/cluster.md)") from None


def _driver_ip(address: str) -> str | None:
    """This machine's address on the route to the head at host:port (a UDP socket's
    connect sends nothing). Ray would otherwise look for the route to a public DNS
    server, warning where there is none (a closed network)."""
    if (head := _head(address)) is None:
        return None
    host, port = head
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.connect((host, int(port)))
            return probe.getsockname()[0]
    except OSError:
        return None


@contextmanager
def connected(address: str) -> Iterator[Any]:
    """The `ray` module, connected to the running cluster at `address` for the block."""
    try:
        import ray
    except ImportError:
        raise SweepError("--ray-address needs Ray, which is not installed: pip install agile-cli[ray]") from None
    _check_reachable(address)
    handlers = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
    options = {"_node_ip_address": ip} if (ip := _driver_ip(address)) else {}
    try:
        # the workers' output goes to the runs' logs, not to this terminal
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING, **options)
    except (ConnectionError, ValueError, RuntimeError) as e:
        raise SweepError(f"--ray-address {address}: cannot connect to a Ray cluster there ({str(e).splitlines()[0]}); "
                         f"start one with `ray start --head` (docs/cluster.md)") from None
    finally:
        # Ray's core puts its own crash handler on SIGTERM, which would end the driver at once:
        # ours again, so that SIGTERM stops the tasks as Ctrl-C does (interrupts.py)
        for signum, handler in handlers.items():
            if handler is not None:
                signal.signal(signum, handler)
    try:
        yield ray
    finally:
        ray.shutdown()


# ------------------------------------------------------------------------------- checks
def _worker_nodes(ray) -> list[dict]:
    return [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) > 0]


def _node_name(node: dict) -> str:
    return f"{node['NodeManagerAddress']} ({node['NodeID'][:8]})"


def _probe_folder(folder: str, marker: str, token: str) -> str | None:
    """On a node: why it cannot use `folder` (it does not see the driver's marker there,
    or cannot write), or None."""
    try:
        seen = (Path(folder) / marker).read_text()
    except OSError:
        seen = None
    if seen != token:
        return (f"does not see {folder} as the driver does (no {marker} there): run directories must be on a "
                f"file system that every node mounts at the same path")
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".ray-write-check-"):
            pass
    except OSError as e:
        return f"cannot write {folder}: {e.strerror}"
    return None


def check_nodes(ray, folder: Path, threads: int) -> None:
    """SweepError unless every node with CPUs sees and can write `folder`, and some node
    has the `threads` CPUs a task asks for (Ray would wait for ever)."""
    nodes = _worker_nodes(ray)
    most = max((int(n["Resources"]["CPU"]) for n in nodes), default=0)
    if threads > most:
        raise SweepError(f"each task needs {threads} CPUs (the config's threads) but the largest node of the "
                         f"Ray cluster has {most}")
    folder.mkdir(parents=True, exist_ok=True)
    token = secrets.token_hex(8)
    marker = folder / f".ray-check-{token}"
    marker.write_text(token)
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    probe = ray.remote(num_cpus=0, **_TASK_OPTIONS)(_probe_folder)
    try:
        refs = [probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False))
                .remote(str(folder), marker.name, token) for n in nodes]
        ready, _ = ray.wait(refs, num_returns=len(refs), timeout=CHECK_TIMEOUT_S)
        for node, ref in zip(nodes, refs):
            if ref not in ready:  # its raylet cannot start a worker: no task would ever run there
                raise SweepError(f"Ray node {_node_name(node)} did not answer the run folder check within "
                                 f"{CHECK_TIMEOUT_S:.0f} s (see its raylet log, `ray status`)")
            if (problem := ray.get(ref)) is not None:
                raise SweepError(f"Ray node {_node_name(node)} {problem}")
    finally:
        marker.unlink(missing_ok=True)


# ------------------------------------------------------------------------------- tasks
@dataclass(frozen=True)
class Task:
    """One Ray task: `fn(*args, on_event)` on a worker; `name` in progress and errors."""

    name: str
    fn: Callable[..., Any]
    args: tuple
    threads: int


class _Mailbox:
    """Progress news from the tasks, gathered for the driver (a Ray actor). A task calls it
    without waiting for the answer: a task blocked in `ray.get` lends its CPUs to the next
    task in the queue, which would then oversubscribe the node."""

    def __init__(self):
        self.items: list[RunEvent] = []

    def put(self, event: RunEvent) -> None:
        self.items.append(event)

    def take(self) -> list[RunEvent]:
        items, self.items = self.items, []
        return items


def _on_worker(fn: Callable[..., Any], args: tuple, mailbox) -> Any:
    """A task's body: `fn`, its events stamped with this node's address and posted by a
    thread of their own. Not by `fn`'s thread: Ray's cancel raises KeyboardInterrupt there,
    and one raised inside Ray's own call to post could be swallowed there."""
    import ray

    node = ray.util.get_node_ip_address()
    outbox: queue.SimpleQueue = queue.SimpleQueue()

    def post() -> None:
        while (event := outbox.get()) is not None:
            mailbox.put.remote(event)

    threading.Thread(target=post, name="agile-progress", daemon=True).start()
    try:
        with _cancellable():
            return fn(*args, lambda event: outbox.put(replace(event, node=node)))
    finally:
        outbox.put(None)


@contextmanager
def _cancellable() -> Iterator[None]:
    """Python's own SIGINT handler for the block. Ray's cancel raises KeyboardInterrupt the
    way `_thread.interrupt_main()` does, which does nothing where SIGINT is ignored, and a
    worker inherits an ignored SIGINT from a cluster started in the background (`ray start
    ... &`, a service): its tasks could not be cancelled. Tasks run in the worker's main
    thread, the only one that may set a handler."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def failure_text(error: Exception, node: str) -> str:
    """What went wrong with a task, in one line for its run's report."""
    import ray.exceptions as rex

    where = f"on node {node}" if node else "on its node"
    if isinstance(error, (rex.WorkerCrashedError, rex.NodeDiedError, rex.LocalRayletDiedError)):
        return (f"its Ray worker {where} died (killed, out of memory, or the node was lost); its training stopped "
                f"at its last checkpoint: rerun the same command to resume it")
    cause = getattr(error, "cause", None)
    if isinstance(cause, OSError) and cause.filename is not None:
        return f"{where}: {cause.filename}: {cause.strerror}"
    last_line = (str(cause or error).strip().splitlines() or [""])[-1]  # a traceback's last line says what
    return f"{where}: {type(cause or error).__name__}: {last_line}"


def run_tasks(ray, tasks: list[Task], on_done: Callable[[Task, Any, str | None, RunEvent | None], None],
              on_event: Callable[[RunEvent], None]) -> None:
    """Run `tasks` on the cluster; as each ends `on_done(task, result, None, news)` or
    `(task, None, failure, news)` with the task's latest news (None if it never started);
    `on_event` for the news in between; both in this thread."""
    mailbox = ray.remote(num_cpus=0)(_Mailbox).remote()
    news: dict[str, RunEvent] = {}  # task name -> its latest event (its node, its action)
    ended: set[str] = set()
    body = ray.remote(_on_worker)
    pending = {body.options(num_cpus=t.threads, name=t.name, **_TASK_OPTIONS).remote(t.fn, t.args, mailbox): t
               for t in tasks}

    def drain() -> None:
        for event in ray.get(mailbox.take.remote()):
            if event.run_dir.name not in ended:  # news posted just before the end can come after it
                news[event.run_dir.name] = event
                on_event(event)

    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
            drain()
            for ref in done:
                task = pending.pop(ref)
                ended.add(task.name)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayError as e:
                    last = news.get(task.name)
                    on_done(task, None, failure_text(e, last.node if last else ""), last)
                else:
                    on_done(task, result, None, news.get(task.name))
    except KeyboardInterrupt:
        _cancel(ray, list(pending))
        raise
    finally:
        ray.kill(mailbox)


def _cancel(ray, refs: list) -> None:
    """Cancel `refs` and wait until their trainings have stopped at a checkpoint; a second
    Ctrl-C meanwhile changes nothing (the stop is under way)."""
    with signals_handled(lambda signum, frame: None):
        for ref in refs:
            ray.cancel(ref)  # queued: never starts; running: KeyboardInterrupt in it (child.wait)
        if refs:
            ray.wait(refs, num_returns=len(refs))


# ------------------------------------------------------------------------------- sweeps
def _sweep_task(run: PlannedRun, on_event: Callable[[RunEvent], None]) -> RunOutcome:
    return run_one(run, on_event, own_session=True)


def run_sweep_on_ray(runs: list[PlannedRun], address: str, on_done: Callable[[RunOutcome], None],
                     on_event: Callable[[RunEvent], None]) -> list[RunOutcome]:
    """`sweep.run_sweep` on the Ray cluster at `address`: one task per run."""
    if not runs:
        return []
    outcomes: list[RunOutcome] = []
    started = time.perf_counter()

    def done(task: Task, outcome: RunOutcome | None, failure: str | None, last: RunEvent | None) -> None:
        if outcome is None:
            action = last.action if last else "start"
            outcome = RunOutcome(task.args[0], action, failure, "failed", None, time.perf_counter() - started)
        outcomes.append(outcome)
        on_done(outcome)

    with connected(address) as ray:
        check_nodes(ray, runs[0].run_dir.parent, max(r.threads for r in runs))
        run_tasks(ray, [Task(r.run_dir.name, _sweep_task, (r,), r.threads) for r in runs], done, on_event)
    return outcomes

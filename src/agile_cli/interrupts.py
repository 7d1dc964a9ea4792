"""Stop signals: Ctrl-C (SIGINT) and SIGTERM (`kill`, `timeout`, a scheduler's pre-emption)
mean the same thing to agile, "stop, keeping what is done".

`sigterm_as_interrupt()` turns SIGTERM into the KeyboardInterrupt that Ctrl-C raises, so
everything a Ctrl-C cleans up (run locks, manifests marked interrupted, logs closed) a
`kill` cleans up too; `stop_requests()` lets a training loop finish its epoch's checkpoint
first; `interrupted_exit_code()` is the shell's 128 + signal of whichever came (130 or 143).

Ctrl-C during imports, made an ordinary interrupt.

A compiled extension interrupted while it initializes can fail in odd ways: numpy left
half-imported (`module 'numpy' has no attribute 'matrix'` a moment later), onnxruntime's
`ImportError: initialization failed`. `interrupts_held()` holds SIGINT (and SIGTERM) for the
length of a block and raises KeyboardInterrupt after it instead, so a heavy import either finishes
or never starts. Outside the main thread (where signals cannot be handled) it does nothing,
and a signal ignored on purpose (SIGINT in a shell's background job) stays ignored.
"""

from __future__ import annotations

import importlib
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from types import ModuleType

STOP_SIGNALS: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)
_stop_signal: int | None = None  # the signal behind the latest stop (None: none came, or Ctrl-C's own KeyboardInterrupt)


def note_stop_signal(signum: int | None) -> None:
    """Record which signal asked to stop (read by `interrupted_exit_code`; None: forget)."""
    global _stop_signal
    _stop_signal = signum


def stop_signal() -> int | None:
    """The signal behind the latest stop, if a handler of this module saw it."""
    return _stop_signal


def interrupted_exit_code() -> int:
    """The shell's convention for a stop: 128 + the signal, 130 for Ctrl-C (the default), 143 for SIGTERM."""
    return 128 + (_stop_signal or signal.SIGINT)


@contextmanager
def signals_handled(handler: Callable, signals: tuple[int, ...] = STOP_SIGNALS) -> Iterator[None]:
    """While inside, `handler(signum, frame)` handles each of `signals`, and the previous
    handlers come back after. In the main thread only (the only one Python runs handlers in);
    a signal ignored on purpose (SIGINT in a shell's background job) stays ignored."""
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in signals:
            if signal.getsignal(signum) is not signal.SIG_IGN:
                previous[signum] = signal.signal(signum, handler)
    try:
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """While inside, SIGTERM raises KeyboardInterrupt as Ctrl-C does (and is recorded as the
    stop's signal)."""
    note_stop_signal(None)

    def interrupt(signum, frame):
        note_stop_signal(signum)
        raise KeyboardInterrupt

    with signals_handled(interrupt, (signal.SIGTERM,)):
        yield


def stop_requests(on_stop: Callable[[int], None]) -> AbstractContextManager[None]:
    """While inside, SIGINT and SIGTERM call `on_stop(signum)` instead of interrupting, so a
    loop can stop at a safe point (a background job's ignored Ctrl-C stays ignored; SIGTERM
    still stops it)."""
    def request(signum, frame):
        note_stop_signal(signum)
        on_stop(signum)

    return signals_handled(request)


@contextmanager
def interrupts_held() -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM for the length of the block; if one came, KeyboardInterrupt
    after it (recorded as the stop's signal)."""
    received: list[int] = []
    try:
        with signals_handled(lambda signum, frame: received.append(signum)):
            yield
    except ImportError:
        if received:  # the import failed because it was interrupted: say so
            note_stop_signal(received[0])
            raise KeyboardInterrupt from None
        raise
    if received:
        note_stop_signal(received[0])
        raise KeyboardInterrupt


def import_held(name: str) -> ModuleType:
    """`importlib.import_module(name)` with Ctrl-C held until it is over."""
    with interrupts_held():
        return importlib.import_module(name)


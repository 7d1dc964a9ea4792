"""Ctrl-C during imports, made an ordinary interrupt.

A compiled extension interrupted while it initializes can fail in odd ways: numpy left
half-imported (`module 'numpy' has no attribute 'matrix'` a moment later), onnxruntime's
`ImportError: initialization failed`. `interrupts_held()` holds SIGINT for the length of
a block and raises KeyboardInterrupt after it instead, so a heavy import either finishes
or never starts. Outside the main thread (where signals cannot be handled), or where SIGINT
is ignored (a background job of a shell), it does nothing.
"""

from __future__ import annotations

import importlib
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType

@contextmanager
def interrupts_held() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        yield  # no signals here, or SIGINT ignored on purpose (a shell's background job): nothing to hold
        return
    received: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    except ImportError:
        if received:  # the import failed because it was interrupted: say so
            raise KeyboardInterrupt from None
        raise
    finally:
        signal.signal(signal.SIGINT, previous)
    if received:
        raise KeyboardInterrupt


def import_held(name: str) -> ModuleType:
    """`importlib.import_module(name)` with Ctrl-C held until it is over."""
    with interrupts_held():
        return importlib.import_module(name)


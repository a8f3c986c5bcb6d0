"""Ctrl-C and SIGTERM as a KeyboardInterrupt, never inside compiled code.

A Python signal handler runs whenever the interpreter next executes bytecode, and a compiled
(numba) search does call back into Python: to build the namedtuples it returns. An exception raised
there unwinds through code that does not expect one and can crash the process. So while a planner
decides (`compiled_decision`), a signal only sets a flag; the KeyboardInterrupt is raised the
moment the decision returns, between decisions, where every caller is ready for it. Outside a
decision the handler raises at once, as Python's own does; and so it does while numba compiles
the decision's code (the first decision after an edit: minutes on a loaded machine), which is
Python throughout and unwinds from a KeyboardInterrupt as from any exception.
"""

from __future__ import annotations

import functools
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import ParamSpec, TypeVar

P = ParamSpec("P")
T = TypeVar("T")
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _State:
    depth = 0  # nested compiled decisions now running
    compiling = 0  # numba compilations now running in the main thread
    listening = False  # the compilations are counted
    pending: int | None = None  # the signal that arrived during one
    received: int | None = None  # the last signal this handler answered


def on_signal(signum: int, frame: FrameType | None) -> None:
    """The handler: defer inside a compiled decision (unless numba is compiling it), raise outside one."""
    _State.received = signum
    if _State.depth and not _State.compiling:
        _State.pending = signum
        return
    _State.pending = None
    raise KeyboardInterrupt


def signalled() -> bool:
    """Whether Ctrl-C or SIGTERM reached this handler: a KeyboardInterrupt is then the user's, not
    one that some code raised itself."""
    return _State.received is not None


def install() -> None:
    """Handle Ctrl-C and SIGTERM alike from now on (main thread only)."""
    _State.received = _State.pending = None
    for signum in SIGNALS:
        signal.signal(signum, on_signal)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _count_compilations() -> None:
    """Count numba's compilations in the main thread (its "numba:compile" event: a compilation,
    not a load from the cache), once per process."""
    if _State.listening:
        return
    from numba.core import event

    class Compilations(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            if _in_main_thread():
                _State.compiling += 1

        def on_end(self, ev: event.Event) -> None:
            if _in_main_thread():
                _State.compiling -= 1

    event.register("numba:compile", Compilations())
    _State.listening = True


@contextmanager
def deferred() -> Iterator[None]:
    """The body runs deaf to Ctrl-C and SIGTERM; one that arrived is raised when it returns. Where
    nobody installed the handler, Ctrl-C's (Python's default) is replaced for the body's life."""
    _count_compilations()
    swapped = _in_main_thread() and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    if swapped:
        signal.signal(signal.SIGINT, on_signal)
    _State.depth += 1
    try:
        yield
    finally:
        _State.depth -= 1
        if swapped:
            signal.signal(signal.SIGINT, signal.default_int_handler)
    if not _State.depth and _State.pending is not None:
        _State.pending = None
        raise KeyboardInterrupt


def compiled_decision(fn: Callable[P, T]) -> Callable[P, T]:
    """Decorate a function that runs compiled code: it is never interrupted midway."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> T:
        with deferred():
            return fn(*args, **kwargs)
        raise AssertionError("unreachable")

    return wrapper

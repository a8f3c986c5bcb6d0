"""Ctrl-C and SIGTERM as a KeyboardInterrupt, never inside compiled code.

A Python signal handler runs whenever the interpreter next executes bytecode, and a compiled
(numba) search does call back into Python: to build the namedtuples it returns. An exception raised
there unwinds through code that does not expect one and can crash the process. So while a planner
decides (`compiled_decision`), a signal only sets a flag; the KeyboardInterrupt is raised the
moment the decision returns, between decisions, where every caller is ready for it. Outside a
decision the handler raises at once, as Python's own does; and so it does while numba compiles
the decision's code (the first decision after an edit: minutes on a loaded machine), which is
Python throughout and unwinds from a KeyboardInterrupt as from any exception.

A handler that raises can also land inside a finalizer (an object's `__del__` run by the garbage
collector: llvmlite's run often), where Python prints the exception as "ignored" and goes on: the
signal would be lost and the run would not stop. `_unraisable` catches exactly that exception and
has the signal delivered again, answered at the main thread's next bytecode outside the finalizer.
"""

from __future__ import annotations

import _thread
import functools
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any, ParamSpec, TypeVar

P = ParamSpec("P")
T = TypeVar("T")
SIGNALS = (signal.SIGINT, signal.SIGTERM)
AGAIN_AFTER = 0.001  # s: a swallowed signal is delivered again this long after its finalizer ended


class _State:
    depth = 0  # nested compiled decisions now running
    compiling = 0  # numba compilations now running in the main thread
    listening = False  # the compilations are counted
    pending: int | None = None  # the signal that arrived during one
    received: int | None = None  # the last signal this handler answered
    repeat: Callable[[], None] | None = None  # what a second signal does (None: as the first)
    raised: BaseException | None = None  # the KeyboardInterrupt this handler raised last
    again = False  # the signal now handled is one a finalizer swallowed, delivered again
    in_hook = False  # `_unraisable` is running
    previous_hook: Callable[[Any], None] | None = None  # sys.unraisablehook before `_unraisable`


def on_signal(signum: int, frame: FrameType | None) -> None:
    """The handler: defer inside a compiled decision (unless numba is compiling it), raise outside one.
    A second signal, while the command still answers the first, goes to `repeat` when one is given."""
    again, _State.again = _State.again, False
    if _State.in_hook:
        _deliver_again(signum)
        return
    if _State.received is not None and _State.repeat is not None and not again:
        _State.repeat()
    _State.received = signum
    if _State.depth and not _State.compiling:
        _State.pending = signum
        return
    _State.pending = None
    _State.raised = KeyboardInterrupt()
    raise _State.raised


def _deliver_again(signum: int) -> None:
    """The signal once more, from another thread a moment later: delivered from here, it would be
    answered inside the hook, where an exception is lost too."""
    _State.again = True
    timer = threading.Timer(AGAIN_AFTER, _thread.interrupt_main, args=(signum,))
    timer.daemon = True
    timer.start()


def _unraisable(unraisable: Any) -> None:
    """sys.unraisablehook: this handler's KeyboardInterrupt, swallowed by a finalizer, is the signal
    delivered again (silently); anything else goes to the previous hook."""
    if unraisable.exc_value is not None and unraisable.exc_value is _State.raised and _State.received is not None:
        _State.raised, _State.in_hook = None, True
        try:
            _deliver_again(_State.received)
        finally:
            _State.in_hook = False
        return
    (_State.previous_hook or sys.__unraisablehook__)(unraisable)


def cut_short(err: BaseException) -> bool:
    """Whether `err` ends a command because of Ctrl-C or SIGTERM: a KeyboardInterrupt, or another
    exception raised after a signal reached this handler, out of code the interrupt cut short
    (numba's compiler stopped midway raises "no compiled object yet")."""
    return isinstance(err, KeyboardInterrupt) or (isinstance(err, Exception) and signalled())


def signalled() -> bool:
    """Whether Ctrl-C or SIGTERM reached this handler: a KeyboardInterrupt is then the user's, not
    one that some code raised itself."""
    return _State.received is not None


def install(repeat: Callable[[], None] | None = None) -> None:
    """Handle Ctrl-C and SIGTERM alike from now on (main thread only); `repeat` answers a second
    signal (the program ends at once: the command is already stopping)."""
    _State.received = _State.pending = _State.raised = None
    _State.repeat = repeat
    if sys.unraisablehook is not _unraisable:
        _State.previous_hook, sys.unraisablehook = sys.unraisablehook, _unraisable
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

"""Ctrl-C and SIGTERM before the command runs and after it has finished: one line, exit 130.

While the modules load, a signal ends the process at once (nothing has been written yet); while a
command runs, `intersect.interrupts` turns it into a KeyboardInterrupt, deferred out of compiled
planner code, that the command answers; once it has finished, a signal while the interpreter shuts
down (Rerun's and the pool's threads) ends the process at once too. Only the program itself (the
`intersect` script, `python -m cli.main`) does this: the app run inside another process (a test's
CliRunner) keeps that process's handlers.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path
from types import FrameType

INTERRUPTED_EXIT = 130
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _Program:
    active = False  # this process is the `intersect` program


def _exit_now(message: str) -> None:
    sys.stderr.write(f"error: {message}\n")
    sys.stderr.flush()
    os._exit(INTERRUPTED_EXIT)


def _while_starting(signum: int, frame: FrameType | None) -> None:
    _exit_now("interrupted while starting: nothing was written")


def _while_leaving(signum: int, frame: FrameType | None) -> None:
    _exit_now("interrupted while exiting: the command had finished")


def is_program(module_name: str) -> bool:
    """Whether cli.main is this process's program: run as `python -m cli.main`, or imported by the
    `intersect` console script."""
    main_file = getattr(sys.modules.get("__main__"), "__file__", None) or ""
    return module_name == "__main__" or Path(main_file).name == "intersect"


def guard_startup(module_name: str) -> None:
    """Called first thing by cli.main: in the program, a signal from now on ends it with one line."""
    if not is_program(module_name):
        return
    _Program.active = True
    for signum in SIGNALS:
        signal.signal(signum, _while_starting)


def guard_exit() -> bool:
    """Called once the command has returned: in the program, a signal from now on ends it at once
    (True); elsewhere nothing is done (False)."""
    if not _Program.active:
        return False
    for signum in SIGNALS:
        signal.signal(signum, _while_leaving)
    return True

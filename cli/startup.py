"""Ctrl-C and SIGTERM before the command runs and after it has finished: one line, exit 130.

The package's first statement (cli/__init__.py) holds both signals back; `guard_startup` then
installs a handler that ends the process at once with one line (while the modules load nothing has
been written) and lets them through: a signal that came in between is answered by it. While a
command runs, `intersect.interrupts` turns a signal into a KeyboardInterrupt, deferred out of
compiled planner code, that the command answers. Once it has finished, `leave` ends the program:
the interpreter's exit hooks run, then the process exits without the interpreter's own teardown,
which first resets both handlers to the system's defaults (a signal in the seconds it then takes,
freeing every module, would end the process silently) and which ends a process whose
KeyboardInterrupt it counts as unhandled by killing it with SIGINT, after the command's line. Only
the program itself (the `intersect` script, `python -m cli.main`) does this: the app run inside
another process (a test's CliRunner) keeps that process's handlers.
"""

from __future__ import annotations

import os
import signal
import sys
from types import FrameType

INTERRUPTED_EXIT = 130
SIGNALS = (signal.SIGINT, signal.SIGTERM)
RUN_DIR_DEFAULT = "runs/latest"  # `intersect run --out`'s default


class _Program:
    active = False  # this process is the `intersect` program


def is_program() -> bool:
    """Whether this process is the `intersect` program: `python -m cli.main`, or the `intersect`
    console script importing cli.main."""
    argv = getattr(sys, "orig_argv", [])
    as_module = any(a == "-m" and b == "cli.main" for a, b in zip(argv, argv[1:], strict=False))
    script = getattr(sys.modules.get("__main__"), "__file__", None) or ""
    return as_module or os.path.basename(script) == "intersect"


def _write_line(message: str) -> None:
    """The one line, written past Python's stderr buffer (the signal may have come in the middle of
    a write to it)."""
    for stream in (sys.stdout, sys.stderr):  # what the command printed comes first
        try:
            stream.flush()
        except (OSError, ValueError, RuntimeError):
            pass
    try:
        os.write(2, f"error: {message}\n".encode(errors="replace"))
    except OSError:
        pass


def resumable_run(argv: list[str]) -> str | None:
    """The run directory of an `intersect run` command line when it holds a run (a manifest) that
    `--resume` finishes; None for any other command."""
    if argv[:1] != ["run"]:
        return None
    out = RUN_DIR_DEFAULT
    for k, arg in enumerate(argv):
        if arg == "--out" and k + 1 < len(argv):
            out = argv[k + 1]
        elif arg.startswith("--out="):
            out = arg.removeprefix("--out=")
    return out if os.path.exists(os.path.join(out, "manifest.json")) else None


def resume_hint() -> str:
    """The end of an interrupted line that names --resume when this command line's run directory
    holds a run to finish; empty otherwise."""
    run = resumable_run(sys.argv[1:])
    return "" if run is None else f"; {run} holds a run: finish it with the same command and --resume"


def interrupted_line() -> str:
    """What to say when a signal stops the program before its command could answer it."""
    return f"interrupted while starting: nothing was written{resume_hint() or '; run the command again'}"


def _exit_now(message: str) -> None:
    _write_line(message)
    os._exit(INTERRUPTED_EXIT)


def _while_starting(signum: int, frame: FrameType | None) -> None:
    _exit_now(interrupted_line())


def _while_leaving(signum: int, frame: FrameType | None) -> None:
    _exit_now("interrupted while exiting: the command had finished")


def guard_startup() -> None:
    """Called by the package's first lines, with both signals held back: in the program, a signal
    from now on ends it with one line; then the signals are let through (in any process)."""
    if is_program():
        _Program.active = True
        for signum in SIGNALS:
            signal.signal(signum, _while_starting)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, SIGNALS)


def guard_exit() -> bool:
    """Called once the command has returned: in the program, a signal from now on ends it at once
    (True); elsewhere nothing is done (False)."""
    if not _Program.active:
        return False
    for signum in SIGNALS:
        signal.signal(signum, _while_leaving)
    return True


def leave(code: int) -> None:
    """End the program with the command's exit code: non-daemon threads are joined and the exit
    hooks run (as a multiprocessing child does before its `os._exit`), the standard streams are
    flushed, and the process ends. Elsewhere (the app inside another process) a SystemExit."""
    if not _Program.active:
        sys.exit(code)
    import atexit
    import threading

    guard_exit()
    threading._shutdown()  # type: ignore[attr-defined]  # what the interpreter's exit runs first
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            code = code or 120  # as the interpreter does when it cannot flush the output
    os._exit(code)
